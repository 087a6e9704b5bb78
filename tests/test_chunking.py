"""Chunk execution: query cadence, interpolation, ensembling, rejection of invalid predictions."""

import numpy as np
import pytest

from chip_vla.layout import ACTION_DIM
from chip_vla.runtime.chunking import ChunkConfig, ChunkExecutor, validate_chunk

IDENT6 = np.array([1, 0, 0, 0, 1, 0.0])


def make_chunk(values: np.ndarray) -> np.ndarray:
    """A (16, 35) chunk whose compliance/hand/base slots carry ``values`` and rotations are identity."""
    c = np.zeros((16, ACTION_DIM))
    for p in range(3):
        c[:, 9 * p + 3: 9 * p + 9] = IDENT6
    c[:, 27:35] = values[:, None]
    return c


def test_query_cadence_and_interpolation():
    ex = ChunkExecutor(ChunkConfig())
    assert ex.needs_query(0.0)
    ex.push(make_chunk(np.arange(16.0)), 0.0)
    assert not ex.needs_query(0.39)
    assert ex.needs_query(0.40)  # 8 policy steps x 50 ms
    a = ex.action(0.125)  # 2.5 policy steps in
    assert a[30] == pytest.approx(2.5)
    assert ex.action(5.0)[30] == pytest.approx(15.0)  # past the end: hold the last step


def test_zero_order_hold_option():
    ex = ChunkExecutor(ChunkConfig(interpolate=False))
    ex.push(make_chunk(np.arange(16.0)), 0.0)
    assert ex.action(0.125)[30] == pytest.approx(2.0)


def test_temporal_ensembling_blends_overlapping_chunks():
    ex = ChunkExecutor(ChunkConfig(ensemble_k=0.0))  # equal weights
    ex.push(make_chunk(np.zeros(16)), 0.0)
    ex.push(make_chunk(np.ones(16)), 0.4)
    assert ex.action(0.5)[30] == pytest.approx(0.5)
    ex2 = ChunkExecutor(ChunkConfig())  # off: the newest plan only
    ex2.push(make_chunk(np.zeros(16)), 0.0)
    ex2.push(make_chunk(np.ones(16)), 0.4)
    assert ex2.action(0.5)[30] == pytest.approx(1.0)


def test_invalid_predictions_are_rejected_and_the_plan_is_held():
    ex = ChunkExecutor(ChunkConfig())
    ex.push(make_chunk(np.arange(16.0)), 0.0)
    bad = make_chunk(np.ones(16))
    bad[3, 5] = np.nan
    assert not ex.push(bad, 0.4)
    assert not ex.push(np.zeros((8, 35)), 0.8)
    par = make_chunk(np.ones(16))
    par[:, 3:9] = [1, 0, 0, 1, 0, 0]
    assert "rot6d" in validate_chunk(par, 16)
    assert ex.rejected == 2 and "NaN" in ex.rejections[0] and "(16, 35)" in ex.rejections[1]
    assert ex.action(0.5)[30] == pytest.approx(10.0)  # still the first chunk


def test_config_validation():
    with pytest.raises(ValueError, match="n_action_steps"):
        ChunkConfig(n_action_steps=20)
