"""``--controller model|learned`` on chip-vla rollout / eval: one short trial through each backend."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chip_vla.app.cli import main
from chip_vla.runtime.control.controller import LocalController
from chip_vla.runtime.control.factory import ControllerChoice, ControllerChoiceError, make_controller
from chip_vla.runtime.g1 import build_model

ROOT = Path(__file__).resolve().parents[1]
CHIP_ONNX = ROOT / "bench" / "chip_policies" / "chip.onnx"
PROTOCOL = ("control_dt", "reset", "step", "current_targets", "reach_spheres", "path_pose", "diag")


@pytest.mark.parametrize("backend", ["model", "learned"])
def test_rollout_runs_one_short_trial_with_each_controller(backend, tmp_path, capsys):
    out = tmp_path / backend
    extra = ["--controller-onnx", str(CHIP_ONNX)] if backend == "learned" else []
    rc = main(["rollout", "--task", "hold_and_wipe", "--policy", "expert", "--seed", "0", "--time-limit", "1.0",
               "--no-progress", "--out", str(out), "--controller", backend, *extra])
    assert rc == 0, capsys.readouterr().err
    info = json.loads((out / "eval_info.json").read_text())
    assert info["controller"]["backend"] == (backend if backend == "model" else f"learned:{CHIP_ONNX}")
    ep = info["per_episode"][0]
    assert ep["time_s"] > 0 and ep["failure_mode"] not in ("error", "policy_error"), ep.get("reason")


def test_both_backends_have_the_protocol_members():
    g1 = build_model()
    for choice in (ControllerChoice(), ControllerChoice("learned", str(CHIP_ONNX))):
        c: LocalController = make_controller(choice, g1)
        missing = [m for m in PROTOCOL if not hasattr(c, m)]
        assert not missing, (choice.kind, missing)


def test_learned_without_a_policy_file_is_one_clear_error(tmp_path, capsys):
    with pytest.raises(ControllerChoiceError, match="--controller-onnx"):
        ControllerChoice("learned")
    rc = main(["eval", "--task", "hold_and_wipe", "--trials", "1", "--out", str(tmp_path / "e"), "--controller",
               "learned"])
    err = capsys.readouterr().err
    assert rc == 2 and "--controller-onnx" in err and len(err.strip().splitlines()) == 1
