"""The learned CHIP controller behind the LocalController Protocol: the ONNX controller alone and the hybrid
(learned waist + arms, model-based legs and planner) that runs the tasks. Structural checks without
``isinstance``: every Protocol member is present and works on a real G1 step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chip_vla.chip.env import CRITIC_EXTRA
from chip_vla.chip.export import export_onnx
from chip_vla.chip.ppo import ActorCritic
from chip_vla.runtime.control.controller import LocalController, StepDiagnostics
from chip_vla.runtime.control.hybrid import UPPER, HybridController, make_learned_controller
from chip_vla.runtime.control.learned_controller import LearnedController
from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS, sonic_gains
from chip_vla.runtime.control.types import ControlInput, MotorCommand, ThreePoint


def protocol_members(proto) -> set[str]:
    names = {n for n in vars(proto) if not n.startswith("_")}
    return names | set(getattr(proto, "__annotations__", {}))


@pytest.fixture(scope="module")
def g1():
    from chip_vla.runtime.g1 import build_model

    return build_model()


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory) -> str:
    """A CHIP export whose actions are 0: q* = SONIC's default pose on the upper body."""
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=(16,), init_std=0.3)
    with torch.no_grad():
        ac.actor[-1].weight.zero_()
        ac.actor[-1].bias.zero_()
    return str(export_onnx(ac, tmp_path_factory.mktemp("chip") / "zero.onnx"))


def check_protocol(ctrl, proprio) -> MotorCommand:
    members = protocol_members(LocalController)
    assert {"diag", "control_dt", "reset", "step", "current_targets", "reach_spheres", "path_pose"} <= members
    missing = [m for m in members if not hasattr(ctrl, m)]
    assert not missing, missing
    assert isinstance(ctrl.control_dt, float) and 0 < ctrl.control_dt <= 0.1
    ctrl.reset(proprio)
    t = ctrl.current_targets()
    assert isinstance(t, ThreePoint) and t.pos.shape == (3, 3) and t.rot.shape == (3, 3, 3)
    centres, radius = ctrl.reach_spheres()
    assert centres.shape == (2, 3) and radius > 0.3
    assert centres[0, 1] > centres[1, 1]  # left shoulder on +y of the pelvis
    cmd = ControlInput(targets=t, compliance=np.array([0.02, 0.0]), hands=np.zeros(2))
    out = ctrl.step(cmd, proprio)
    for name in ("q", "dq", "kp", "kd", "tau"):
        assert getattr(out, name).shape == (29,) and np.all(np.isfinite(getattr(out, name)))
    for m in protocol_members(StepDiagnostics):
        assert hasattr(ctrl.diag, m), m
    xy, yaw = ctrl.path_pose()
    assert np.shape(xy) == (2,) and np.isfinite(yaw)
    return out


def test_learned_controller_satisfies_the_protocol(g1, zero_policy):
    from chip_vla.runtime.sim.physics import G1Sim

    sim = G1Sim(g1)
    ctrl = LearnedController(zero_policy, g1=g1)
    out = check_protocol(ctrl, sim.proprio())
    np.testing.assert_allclose(out.q[UPPER], np.array(SONIC_DEFAULT_JOINT_POS)[UPPER], atol=1e-6)
    # 1/k outside [0, 0.05] is clamped with a warning (as in the model-based controller)
    bad = ControlInput(targets=ctrl.current_targets(), compliance=np.array([0.2, -0.01]), hands=np.zeros(2))
    ctrl.step(bad, sim.proprio())
    assert any("clamped" in w for w in ctrl.diag.warnings)
    np.testing.assert_allclose(ctrl.diag.obs[0, 21:23], [0.5, 0.0])  # x 10 of the clamped [0.05, 0]


def test_hybrid_takes_the_upper_body_from_the_policy_and_balances_on_the_model_legs(g1, zero_policy):
    from chip_vla.runtime.sim.loop import SimControlLoop

    ctrl = make_learned_controller(g1, zero_policy)
    assert isinstance(ctrl, HybridController) and ctrl.every == 2  # 50 Hz policy over the 100 Hz legs
    loop = SimControlLoop(g1, controller=ctrl)
    out = check_protocol(ctrl, loop.sim.proprio())
    gains = sonic_gains()
    np.testing.assert_allclose(out.kp[UPPER], gains.kp[UPPER])  # waist + arms: the policy's SONIC PD
    np.testing.assert_allclose(out.q[UPPER], np.array(SONIC_DEFAULT_JOINT_POS)[UPPER], atol=1e-6)
    assert np.all(out.kp[:12] > gains.kp[:12] * 0.5) or np.any(out.tau[:12] != 0)  # legs: the model-based law
    assert not out.coupling or all(np.all(j < 12) for j, _, _ in out.coupling)
    loop.reset()
    cmd = ControlInput(targets=ctrl.current_targets(), compliance=np.zeros(2), hands=np.zeros(2))
    for _ in range(150):  # 1.5 s standing, no base assist
        loop.step(cmd)
    assert ctrl.fault is None
    assert loop.sim.pelvis_height() > 0.6
