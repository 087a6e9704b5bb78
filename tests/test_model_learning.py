"""The policy learns a known function of image, state and instruction — and cannot learn shuffled labels.

Data (tests/test_model_helpers.py): a coloured square at (u, v) in both cameras; the 16-step chunk
depends on (u, v), on the state and on the task (which hand). Error metric: R² of the sampled
chunk (4 Euler steps, fixed noise) over the action dimensions that vary, in normalised units,
on held-out samples. Thresholds: trained R² > 0.65; with the training labels permuted across
samples (same marginals, no relation to the inputs) R² < 0.2 (predicting the mean gives 0,
sampling the marginal about -1).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model_helpers import INSTRUCTIONS, known_data, single_thread, tiny_config, tiny_train  # noqa: F401 (fixture)

from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE
from chip_vla.model.checkpoint import load_policy
from chip_vla.model.configuration_chip_vla import RunConfig
from chip_vla.train.training import finetune

STEPS = 700

pytestmark = pytest.mark.usefixtures("single_thread")


def _r2_on_val(policy, data) -> float:
    v = data.val
    obs = {BATCH_IMAGES: torch.from_numpy(v.images), BATCH_STATE: torch.from_numpy(v.state),
           BATCH_INSTRUCTION: [INSTRUCTIONS[t] for t in v.task]}
    noise = torch.randn(len(v), 16, 35, generator=torch.Generator().manual_seed(0))
    pred = policy.predict_action_chunk(obs, noise=noise).numpy()
    st = data.stats
    half = (st.action_high - st.action_low) / 2
    vary = half > 1e-6
    err = ((pred - v.action) / np.where(vary, half, 1.0))[..., vary]
    dev = ((v.action - v.action.mean(0, keepdims=True)) / np.where(vary, half, 1.0))[..., vary]
    return float(1.0 - (err**2).mean() / (dev**2).mean())


def _train(tmp_path, shuffle: bool) -> float:
    data = known_data(shuffle_labels=shuffle)
    cfg = RunConfig(model=tiny_config(hidden_size=64, num_heads=4, ff_mult=4),
                    train=tiny_train(steps=STEPS, batch_size=64, lr=3e-3, save_every=STEPS, val_every=STEPS,
                                     log_every=50, val_batches=0))
    out = tmp_path / ("shuffled" if shuffle else "true")
    result = finetune(out, data, cfg, progress=False)
    assert result.step == STEPS
    return _r2_on_val(load_policy(out), data)


@pytest.mark.timeout(600)
def test_learns_known_function_and_not_shuffled_labels(tmp_path):
    r2_true = _train(tmp_path, shuffle=False)
    r2_shuffled = _train(tmp_path, shuffle=True)
    assert r2_true > 0.65, f"trained policy R² {r2_true:.3f} <= 0.65"
    assert r2_shuffled < 0.2, f"shuffled-label policy R² {r2_shuffled:.3f} >= 0.2 (it should not generalise)"
