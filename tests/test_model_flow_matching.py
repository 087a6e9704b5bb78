"""Flow-matching maths (chip_vla.model.flow_matching): time law, path, Euler integration, masking."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_model_helpers import known_data, single_thread, tiny_config  # noqa: F401 (fixture)

from chip_vla.constants import BATCH_ACTION, BATCH_ACTION_PAD
from chip_vla.model import flow_matching as fm
from chip_vla.model.modeling_chip_vla import ChipVLAPolicy, fill_padded

S, ALPHA = 0.999, 1.5

pytestmark = pytest.mark.usefixtures("single_thread")


def test_time_range_and_distribution_match_gr00t_law():
    n = 60_000
    t = fm.sample_time(n, alpha=ALPHA, beta=1.0, s=S, generator=torch.Generator().manual_seed(0)).double()
    lo = (S - 1.0) / S
    assert t.min() >= lo - 1e-12 and t.max() <= 1.0
    assert t.min() < lo + 0.01  # the noisy end is reached
    # P(t <= x) = P(u >= s (1 - x)) = 1 - (s (1 - x))^alpha for u ~ Beta(alpha, 1)
    x = torch.sort(t).values
    cdf_model = 1.0 - (S * (1.0 - x)).clamp(0, 1) ** ALPHA
    cdf_emp = torch.arange(1, n + 1, dtype=torch.float64) / n
    ks = float((cdf_emp - cdf_model).abs().max())
    assert ks < 1.63 / math.sqrt(n), f"KS distance {ks:.4f} (1 % critical value {1.63 / math.sqrt(n):.4f})"
    assert float((t < 0.5).double().mean()) > 0.6  # noisy times are favoured (1 - 0.4995^1.5 = 0.647)


def test_beta_sampler_moments_for_other_shapes():
    for a, b in ((0.7, 2.0), (2.0, 3.0)):
        u = S - S * fm.sample_time(80_000, alpha=a, beta=b, s=S, generator=torch.Generator().manual_seed(1)).double()
        mean, var = a / (a + b), a * b / ((a + b) ** 2 * (a + b + 1))
        assert abs(float(u.mean()) - mean) < 0.005
        assert abs(float(u.var()) - var) < 0.003


def test_time_sampling_is_reproducible_with_a_generator():
    a = fm.sample_time(64, generator=torch.Generator().manual_seed(5))
    b = fm.sample_time(64, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_discretize_time_buckets():
    t = torch.tensor([(S - 1) / S, 0.0, 0.2499, 0.25, 0.5, 0.9999, 1.0])
    assert fm.discretize_time(t, 1000).tolist() == [0, 0, 249, 250, 500, 999, 999]


def test_path_ends_and_velocity_is_its_time_derivative():
    g = torch.Generator().manual_seed(0)
    noise, action = torch.randn(3, 16, 35, generator=g), torch.randn(3, 16, 35, generator=g)
    ones = torch.ones(3)
    assert torch.allclose(fm.interpolate(noise, action, 0 * ones), noise)  # t = 0 is noise
    assert torch.allclose(fm.interpolate(noise, action, ones), action)  # t = 1 is the action
    t, h = torch.tensor([0.1, 0.5, 0.9]), 1e-3
    fd = (fm.interpolate(noise, action, t + h) - fm.interpolate(noise, action, t - h)) / (2 * h)
    assert torch.allclose(fd, fm.target_velocity(noise, action), atol=1e-3)


@pytest.mark.parametrize("n", [1, 4, 10])
def test_euler_follows_the_straight_path_field_exactly(n):
    # v(x, t) = (a - x) / (1 - t) is the flow of x_t = (1 - t) x0 + t a: Euler stays on the line
    a = torch.tensor([[2.0, -1.0, 0.5]])
    x0 = torch.tensor([[0.3, 0.7, -2.0]])
    seen = []

    def v(x, t):
        seen.append(t)
        return (a - x) / (1.0 - t)

    x1 = fm.euler_integrate(v, x0, n)
    assert torch.allclose(x1, a, atol=1e-6)
    assert seen == pytest.approx([k / n for k in range(n)])  # evaluated at t_k = k / n, from noise


def test_euler_on_linear_field_matches_the_discrete_solution():
    x0 = torch.tensor([1.0, -2.0])
    for n in (1, 4, 50):
        x1 = fm.euler_integrate(lambda x, t: x, x0, n)  # dx/dt = x
        assert torch.allclose(x1, x0 * (1 + 1 / n) ** n)
    assert torch.allclose(fm.euler_integrate(lambda x, t: x, x0, 2000), x0 * math.e, rtol=1e-3)
    with pytest.raises(ValueError, match="num_steps"):
        fm.euler_integrate(lambda x, t: x, x0, 0)


def test_masked_mse_ignores_padded_steps():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.randn(2, 4, 3, generator=g), torch.randn(2, 4, 3, generator=g)
    pad = torch.tensor([[False, False, True, True], [False, False, False, False]])
    manual = ((pred - target) ** 2)[~pad].mean()
    assert torch.allclose(fm.masked_mse(pred, target, pad), manual)
    pred2 = pred.clone()
    pred2[pad] = 1e6  # garbage where padded
    assert torch.allclose(fm.masked_mse(pred2, target, pad), manual)
    assert float(fm.masked_mse(pred, target, torch.ones(2, 4, dtype=torch.bool))) == 0.0
    assert torch.allclose(fm.masked_mse(pred, target, None), ((pred - target) ** 2).mean())


def test_policy_loss_ignores_padded_actions_but_not_valid_ones():
    data = known_data(n_train=8, n_val=4, pad_last=6)
    policy = ChipVLAPolicy.create(tiny_config(), data.stats, data.instructions)
    batch = torch.utils.data.default_collate([data.train[i] for i in range(8)])
    assert batch[BATCH_ACTION_PAD].any()

    def loss(b):
        return float(policy(b, generator=torch.Generator().manual_seed(3))[0].detach())

    base = loss(batch)
    garbage = dict(batch)
    garbage[BATCH_ACTION] = torch.where(batch[BATCH_ACTION_PAD][..., None], torch.full_like(batch[BATCH_ACTION], 99.0),
                                        batch[BATCH_ACTION])
    assert loss(garbage) == pytest.approx(base, rel=1e-6)
    changed = dict(batch)
    changed[BATCH_ACTION] = batch[BATCH_ACTION] + (~batch[BATCH_ACTION_PAD])[..., None] * 0.5
    assert abs(loss(changed) - base) > 1e-3
    assert np.isfinite(base)


def test_fill_padded_repeats_the_last_valid_step():
    a = torch.arange(2 * 4 * 1, dtype=torch.float32).reshape(2, 4, 1)
    pad = torch.tensor([[False, False, True, True], [False, False, False, False]])
    assert fill_padded(a, pad)[..., 0].tolist() == [[0, 1, 1, 1], [4, 5, 6, 7]]


def test_vl_tokens_once_per_chunk_and_one_velocity_per_flow_step(monkeypatch):
    data = known_data(n_train=4, n_val=2)
    policy = ChipVLAPolicy.create(tiny_config(num_inference_steps=4), data.stats, data.instructions)
    calls = {"vl": 0, "v": 0}
    enc, vel = policy.model.encode_vl, policy.model.velocity

    def count(key, fn):
        def wrapped(*a, **k):
            calls[key] += 1
            return fn(*a, **k)
        return wrapped

    monkeypatch.setattr(policy.model, "encode_vl", count("vl", enc))
    monkeypatch.setattr(policy.model, "velocity", count("v", vel))
    obs = {k: v[:2] for k, v in torch.utils.data.default_collate([data.train[i] for i in range(2)]).items()}
    policy.predict_action_chunk(obs)
    assert calls == {"vl": 1, "v": 4}
