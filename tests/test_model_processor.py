"""Normalisation in/out, Gram–Schmidt of rot6d outputs, clamping (chip_vla.model.processor_chip_vla)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chip_vla import layout, rotations
from chip_vla.model.errors import DatasetMismatchError
from chip_vla.model.processor_chip_vla import ROT6D_SLICES, ChipVLAProcessor, NormStats, gram_schmidt_rot6d


def _stats(seed: int = 0) -> NormStats:
    rng = np.random.default_rng(seed)
    s_lo = rng.uniform(-2, 0, layout.STATE_DIM)
    a_lo = rng.uniform(-2, 0, layout.ACTION_DIM)
    s_hi = s_lo + rng.uniform(0.1, 3, layout.STATE_DIM)
    a_hi = a_lo + rng.uniform(0.1, 3, layout.ACTION_DIM)
    a_hi[5] = a_lo[5]  # a constant dimension
    return NormStats(s_lo, s_hi, a_lo, a_hi)


def test_range_maps_to_minus_one_one_and_back():
    st = _stats()
    p = ChipVLAProcessor(st)
    lo, hi = torch.tensor(st.action_low, dtype=torch.float32), torch.tensor(st.action_high, dtype=torch.float32)
    n_lo, n_hi = p.normalize_action(lo[None, None]), p.normalize_action(hi[None, None])
    varying = torch.tensor(st.action_high > st.action_low)
    assert torch.allclose(n_lo[0, 0][varying], -torch.ones(int(varying.sum())), atol=1e-5)
    assert torch.allclose(n_hi[0, 0][varying], torch.ones(int(varying.sum())), atol=1e-5)
    assert float(n_lo[0, 0, 5]) == 0.0 and float(n_hi[0, 0, 5]) == 0.0  # constant dim -> 0, not inf
    x = torch.randn(4, 16, layout.ACTION_DIM)
    back = p.unnormalize_action(p.normalize_action(x))
    assert torch.allclose(back[..., varying], x[..., varying], atol=1e-5)
    # a dimension constant in the data decodes to its constant, whatever the network outputs
    assert torch.all(p.unnormalize_action(torch.randn(4, 16, layout.ACTION_DIM))[..., 5] == float(st.action_low[5]))
    s = torch.tensor(st.state_high, dtype=torch.float32)[None]
    assert torch.allclose(p.normalize_state(s), torch.ones_like(s), atol=1e-5)


def test_gram_schmidt_matches_the_numpy_rotation_rows():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 6))
    ours = gram_schmidt_rot6d(torch.tensor(x)).numpy()
    R = rotations.rot6d_to_matrix(x)
    np.testing.assert_allclose(ours, R[:, :2, :].reshape(50, 6), atol=1e-9)
    rows = ours.reshape(50, 2, 3)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", rows, rows), np.broadcast_to(np.eye(2), (50, 2, 2)),
                               atol=1e-9)


def test_gram_schmidt_keeps_rows_not_columns():
    # Rz(30 deg): rows (c, -s, 0), (s, c, 0). A column convention would give (c, s, 0), (-s, c, 0).
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    x = torch.tensor(rotations.matrix_to_rot6d(R)) * 3.0  # scaled: GS must renormalise
    np.testing.assert_allclose(gram_schmidt_rot6d(x).numpy(), [c, -s, 0, s, c, 0], atol=1e-12)


def test_postprocess_orthonormalises_and_clamps_only_what_it_should():
    p = ChipVLAProcessor(_stats())
    a = torch.randn(3, 16, layout.ACTION_DIM) * 2
    a[..., layout.ACTION_COMPLIANCE] = torch.tensor([-0.3, 0.2])
    a[..., layout.ACTION_HANDS] = torch.tensor([1.7, -0.4])
    out = p.postprocess(a)
    assert torch.all(out[..., layout.ACTION_COMPLIANCE] == torch.tensor([0.0, layout.COMPLIANCE_MAX]))
    assert torch.all(out[..., layout.ACTION_HANDS] == torch.tensor([1.0, 0.0]))
    for sl in ROT6D_SLICES:
        rows = out[..., sl].reshape(-1, 2, 3)
        gram = rows @ rows.transpose(1, 2)
        assert torch.allclose(gram, torch.eye(2).expand_as(gram), atol=1e-5)
    untouched = torch.ones(layout.ACTION_DIM, dtype=torch.bool)
    for sl in (*ROT6D_SLICES, layout.ACTION_COMPLIANCE, layout.ACTION_HANDS):
        untouched[sl] = False
    assert torch.equal(out[..., untouched], a[..., untouched])  # positions and base commands pass through
    assert len(ROT6D_SLICES) == 3


def test_stats_from_the_data_layer_and_bad_sizes():
    from chip_vla.data.stats import compute_stats

    rng = np.random.default_rng(0)
    ds = compute_stats(rng.normal(size=(100, layout.STATE_DIM)), rng.uniform(0, 0.04, (100, layout.ACTION_DIM)))
    st = NormStats.from_dataset_stats(ds)
    np.testing.assert_array_equal(st.action_high, ds.action.high)
    np.testing.assert_array_equal(st.state_low, ds.state.low)
    bad = NormStats(st.state_low[:57], st.state_high, st.action_low, st.action_high)
    with pytest.raises(DatasetMismatchError, match="state_low"):
        bad.validate("stats.json")


def test_relative_positions_encode_target_minus_measured_and_decode_back():
    from chip_vla.model.processor_chip_vla import relative_selection

    st = _stats(1)
    rel = ChipVLAProcessor(st, relative_positions=("left_wrist", "right_wrist"))
    ab = ChipVLAProcessor(st)
    state = torch.randn(3, layout.STATE_DIM)
    action = torch.randn(3, 16, layout.ACTION_DIM)
    off = torch.zeros(3, 1, layout.ACTION_DIM)
    off[..., 9:12], off[..., 18:21] = state[:, None, 38:41], state[:, None, 47:50]  # the measured wrist positions
    assert torch.allclose(rel.normalize_action(action, state), ab.normalize_action(action - off), atol=1e-6)
    varying = torch.tensor(st.action_high > st.action_low)
    back = rel.unnormalize_action(rel.normalize_action(action, state), state)
    assert torch.allclose(back[..., varying], action[..., varying], atol=1e-5)
    assert relative_selection(("head",)).sum() == 3 and relative_selection(()).sum() == 0
    with pytest.raises(DatasetMismatchError, match="needs the observation's state"):
        rel.normalize_action(action)
    assert torch.equal(ab.normalize_action(action), ab.normalize_action(action, state))  # absolute ignores state
