"""scripts/expert_tolerance.py: the injected wrist error is a constant of the asked size per trial and hand,
on the wrist positions only, reproducible per seed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from chip_vla import layout

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "expert_tolerance.py"


class _Stub:
    phase = "reach"

    def reset(self, env, seed: int) -> None:
        pass

    def select_action(self, obs) -> np.ndarray:
        return np.arange(layout.ACTION_DIM, dtype=np.float64)


def _module(monkeypatch):
    spec = importlib.util.spec_from_file_location("expert_tolerance", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr("chip_vla.tasks.policy.make_expert", lambda task: _Stub())
    return mod


def test_offset_is_constant_of_the_bias_size_on_wrist_positions_only(monkeypatch) -> None:
    mod = _module(monkeypatch)
    e = mod.OffsetExpert(None, bias_m=0.02, noise_m=0.0)
    e.reset(None, seed=1003)
    clean = np.arange(layout.ACTION_DIM, dtype=np.float64)
    a, b = e.select_action({}), e.select_action({})
    np.testing.assert_array_equal(a, b)  # constant over the trial
    d = a - clean
    for k, point in enumerate(("left_wrist", "right_wrist")):
        assert abs(np.linalg.norm(d[layout.ACTION[f"{point}.pos"]]) - 0.02) < 1e-12
        np.testing.assert_allclose(d[layout.ACTION[f"{point}.pos"]], e.offset[k], atol=1e-12)
    untouched = np.ones(layout.ACTION_DIM, bool)
    untouched[layout.ACTION["left_wrist.pos"]] = untouched[layout.ACTION["right_wrist.pos"]] = False
    assert np.all(d[untouched] == 0)
    assert e.phase == "reach"  # the evaluator's reads reach the inner expert
    f = mod.OffsetExpert(None, bias_m=0.02, noise_m=0.0)
    f.reset(None, seed=1003)
    np.testing.assert_array_equal(f.offset, e.offset)  # the same seed, the same direction
    f.reset(None, seed=1004)
    assert not np.allclose(f.offset, e.offset)
