"""The compliant local controller obeys the CHIP contract in the MuJoCo sim (measured, not assumed).

Hooke's-law pushes use the base assist in mode 'hold' (the pelvis is pinned by a soft weld),
as the issue allows; displacements are measured in the root frame. Balance runs with it off.
"""

import numpy as np
import pytest

from chip_vla.runtime import experiments as ex
from chip_vla.runtime.control.types import CommandError, ControlInput
from chip_vla.runtime.g1 import build_model
from chip_vla.runtime.sim.physics import SimulationError


@pytest.fixture(scope="module")
def g1():
    return build_model()


@pytest.fixture(scope="module")
def pushed(g1):
    loop = ex.make_loop(g1, "hold")
    hold = ex.move_to(loop, ex.PUSH_POSE)
    return loop, hold


@pytest.mark.parametrize(("c", "f", "axis", "sign"), [
    (0.01, 5.0, 0, 1), (0.01, 10.0, 1, 1), (0.02, 2.0, 0, -1), (0.02, 2.0, 2, -1), (0.02, 5.0, 2, 1),
    (0.05, 2.0, 0, 1),
    (0.05, 2.0, 1, -1),
])
def test_hookes_law_per_hand(pushed, c, f, axis, sign):
    loop, hold = pushed
    F = np.zeros(3)
    F[axis] = sign * f
    r = ex.push_trial(loop, hold, 1, c, F)
    ex.run_for(loop, hold, 1.0)
    assert r.excluded is None, r.excluded
    assert r.rel_err is not None and r.rel_err <= 0.15, r
    assert r.assists["base_assist"] == "hold"


def test_stiff_mode_holds_20n(pushed):
    loop, hold = pushed
    for F in ([20.0, 0, 0], [0, 0, -20.0]):
        r = ex.push_trial(loop, hold, 1, 0.0, np.array(F))
        ex.run_for(loop, hold, 1.0)
        assert np.linalg.norm(r.displacement) <= 0.01, r


def test_both_hands_different_compliance(pushed):
    loop, hold = pushed
    cmd = ControlInput(hold.targets, np.array([0.01, 0.04]), hold.hands, hold.base)
    x0 = ex.run_for(loop, cmd, 1.5, record=True)[-50:].mean(0)
    loop.sim.external_force[0] = [5.0, 0, 0]
    loop.sim.external_force[1] = [2.0, 0, 0]
    x1 = ex.run_for(loop, cmd, 2.5, record=True)[-50:].mean(0)
    loop.sim.external_force[:] = 0
    ex.run_for(loop, hold, 1.0)
    d_left, d_right = (x1 - x0)[1, 0], (x1 - x0)[2, 0]
    assert d_left == pytest.approx(0.05, rel=0.15)
    assert d_right == pytest.approx(0.08, rel=0.15)


def test_online_switch_compliant_to_stiff(g1):
    r = ex.switch_trial(g1, c_from=0.05, c_to=0.0, force=2.0)
    assert r.disp_before > 0.08  # it really yielded first
    assert r.settle_s is not None and r.settle_s <= 1.0, r


def test_tracking_smooth_targets(g1):
    for c in (0.0, 0.05):
        r = ex.tracking_trial(c, seeds=range(2), duration_s=5.0, g1=g1)
        assert r.fell == 0
        assert r.pos_err_m <= 0.02, r
        assert r.rot_err_rad <= 0.10, r


def test_balance_stand_squat_turn_walk(g1):
    st = ex.stand_trial(10.0, seed=1, g1=g1)
    assert not st.fell and st.assists["base_assist"] == "off"
    sq = ex.squat_trial(0.52, g1=g1)
    assert not sq.fell and sq.min_height_m <= 0.55 and sq.final_height_m > 0.72
    turn = ex.locomotion_trial("turn", "walk", g1=g1)
    assert not turn.fell and abs(turn.yaw_change_rad - np.pi / 2) < 0.25
    walk = ex.locomotion_trial("walk", "walk", g1=g1)
    assert not walk.fell and walk.distance_m == pytest.approx(1.0, abs=0.15)


def test_bad_commands_are_rejected_with_clear_messages(g1):
    loop = ex.make_loop(g1, "off")
    good = loop.hold_input().to_action()
    with pytest.raises(CommandError, match="35 floats"):
        ControlInput.from_action(good[:30])
    bad = good.copy()
    bad[3:9] = [1, 0, 0, 2, 0, 0]  # parallel rows: not a rotation
    with pytest.raises(CommandError, match="rot6d cannot be decoded"):
        ControlInput.from_action(bad)
    nan = good.copy()
    nan[20] = np.nan
    with pytest.raises(CommandError, match="right_wrist.pos.z"):
        ControlInput.from_action(nan)


def test_compliance_clamped_and_nan_targets_held(g1):
    loop = ex.make_loop(g1, "off")
    cmd = loop.hold_input()
    loop.step(cmd)
    too_soft = ControlInput(cmd.targets, np.array([0.2, -1.0]), cmd.hands, cmd.base)
    loop.step(too_soft)
    d = loop.controller.diag
    assert any("clamped" in w for w in d.warnings)
    np.testing.assert_allclose(d.stiffness, [1 / 0.05, loop.controller.cfg.impedance.k_max])
    t = cmd.targets.copy()
    t.pos[2] = np.nan
    loop.step(ControlInput(t, cmd.compliance, cmd.hands, cmd.base))
    assert any("holding the last valid" in w for w in loop.controller.diag.warnings)
    assert np.all(np.isfinite(loop.sim.d.qpos))


def test_targets_outside_reach_are_saturated(g1):
    loop = ex.make_loop(g1, "off")
    cmd = loop.hold_input()
    t = cmd.targets.copy()
    t.pos[2] = [3.0, -2.0, 1.0]
    for _ in range(50):
        loop.step(ControlInput(t, cmd.compliance, cmd.hands, cmd.base))
    assert loop.controller.diag.target_clipped[2]
    assert not loop.controller.diag.target_clipped[1]
    assert not ex.fallen(loop)


def test_nan_in_simulation_state_stops_the_sim(g1):
    loop = ex.make_loop(g1, "off")
    loop.sim.d.qvel[10] = np.nan
    with pytest.raises(SimulationError, match="diverged"):
        loop.sim.step(1)


def test_unidirectional_compliance_along_hand_axis(g1):
    import dataclasses

    from chip_vla.runtime.control.controller import ControllerConfig, ImpedanceConfig, ModelBasedController
    from chip_vla.runtime.sim.loop import SimControlLoop
    from chip_vla.runtime.sim.physics import BaseAssistConfig

    cfg = ControllerConfig(impedance=dataclasses.replace(ImpedanceConfig(), unidirectional=True))
    loop = SimControlLoop(g1, ModelBasedController(g1, cfg), assist=BaseAssistConfig(mode="hold"))
    loop.reset()
    hold = ex.move_to(loop, np.array([[0.30, 0.17, 0.05], [0.30, -0.17, 0.05]]))  # hand axis pointing free
    ex.run_for(loop, hold, 0.5)
    R = loop.sim.d.site_xmat[g1.site("right_wrist")].reshape(3, 3)
    n = R @ np.array(cfg.impedance.axis)
    across = np.cross(n, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    along = ex.push_trial(loop, hold, 1, 0.02, 2.0 * n)
    ex.run_for(loop, hold, 1.0)
    side = ex.push_trial(loop, hold, 1, 0.02, 5.0 * across)
    assert along.rel_err is not None and along.rel_err <= 0.15, along
    assert abs(side.along) <= 0.005, side  # stiff across the compliant axis
