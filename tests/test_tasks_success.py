"""Success predicates and failure modes on hand-made task states (true and false cases)."""

import dataclasses
from types import SimpleNamespace

import pytest

from chip_vla.tasks import success as S
from chip_vla.tasks.kind import get_kind
from chip_vla.tasks.results import wilson_interval
from chip_vla.tasks.spec import BoxLiftSuccess
from chip_vla.tasks.visibility import InkVisibility


def ev_of(kind: str, time_limit_s: float, box: BoxLiftSuccess | None = None):
    """The registered kind's evaluator (what TaskEnv builds), on a minimal spec."""
    return get_kind(kind).make_evaluator(SimpleNamespace(time_limit_s=time_limit_s, success=box or BoxLiftSuccess()))


UP = S.TaskState(time_s=1.0, pelvis_height_m=0.76, pelvis_up_z=1.0)


def box_state(**kw) -> S.TaskState:
    base = dict(box_pos=(0.0, 0.45, 0.65), box_speed_mps=0.0, box_bottom_z=0.53, box_on_table=True,
                box_on_floor=False, box_hand_contact=False, table_top_z=0.53, table_center=(0.0, 0.45),
                table_half=(0.22, 0.20), stand_top_z=0.30)
    base.update(kw)
    return dataclasses.replace(UP, **base)


def test_fallen():
    assert not S.robot_fallen(UP)
    assert S.robot_fallen(dataclasses.replace(UP, pelvis_height_m=0.30))
    assert S.robot_fallen(dataclasses.replace(UP, pelvis_up_z=0.5))  # tilted 60 deg
    assert not S.robot_fallen(dataclasses.replace(UP, pelvis_height_m=0.50, pelvis_up_z=0.9))  # a squat


def test_fallen_onto_the_board():
    """Fallen forward onto the board: the pelvis can stay fairly upright while the torso/head rests on it."""
    resting = dataclasses.replace(UP, pelvis_height_m=0.70, pelvis_up_z=0.93, torso_up_z=0.80, trunk_on_fixture=True)
    assert S.robot_fallen(resting)  # pelvis criteria alone would not catch it
    assert not S.robot_fallen(dataclasses.replace(resting, trunk_on_fixture=False))
    # torso pitched far over (> 60 deg), no contact: fallen; 55 deg is not (the box squat tilts it ~40 deg)
    assert S.robot_fallen(dataclasses.replace(UP, pelvis_up_z=0.95, torso_up_z=0.45))
    assert not S.robot_fallen(dataclasses.replace(UP, pelvis_up_z=0.95, torso_up_z=0.57))
    # the expert's wiping lean (0.3 rad) and the box squat's lean: not fallen
    assert not S.robot_fallen(dataclasses.replace(UP, torso_up_z=0.955))
    assert not S.robot_fallen(dataclasses.replace(UP, pelvis_height_m=0.50, pelvis_up_z=0.9, torso_up_z=0.76))
    # a wiping hand touching the board is not the trunk: the default (no trunk contact) stays upright
    assert not S.robot_fallen(dataclasses.replace(UP, held=(None, "wiper"), ink_total=10, ink_left=3))


def test_fallen_onto_the_board_ends_the_wipe():
    ev = ev_of("wipe_whiteboard", 120.0)
    v = ev.update(dataclasses.replace(UP, held=(None, "wiper"), ink_total=10, ink_left=3, trunk_on_fixture=True))
    assert v.done and not v.success and v.failure_mode == "fell" and v.progress == pytest.approx(0.7)


def test_ink_all_erased():
    assert S.ink_all_erased(dataclasses.replace(UP, ink_total=20, ink_left=0))
    assert not S.ink_all_erased(dataclasses.replace(UP, ink_total=20, ink_left=1))
    assert not S.ink_all_erased(UP)  # a board with no ink is not a success
    assert S.ink_progress(dataclasses.replace(UP, ink_total=20, ink_left=5)) == pytest.approx(0.75)


def test_board_held():
    assert S.board_held(dataclasses.replace(UP, held=("board", "wiper")))
    assert not S.board_held(dataclasses.replace(UP, held=(None, "wiper")))


def test_box_resting_on_table():
    tol, v = 0.02, 0.05
    assert S.box_resting_on_table(box_state(), tol, v)
    assert not S.box_resting_on_table(box_state(box_on_table=False), tol, v)  # not touching it
    assert not S.box_resting_on_table(box_state(box_bottom_z=0.60), tol, v)  # hovering above
    assert not S.box_resting_on_table(box_state(box_speed_mps=0.2), tol, v)  # still sliding
    assert not S.box_resting_on_table(box_state(box_pos=(0.0, 0.20, 0.65)), tol, v)  # centre off the edge
    assert not S.box_resting_on_table(box_state(box_pos=None), tol, v)


def test_box_lifted():
    assert S.box_lifted(box_state(box_bottom_z=0.40), 0.03)
    assert not S.box_lifted(box_state(box_bottom_z=0.31), 0.03)
    assert not S.box_lifted(box_state(box_bottom_z=0.40, box_on_floor=True), 0.03)


def test_box_evaluator_needs_lift_rest_and_release():
    ev = ev_of("box_lift", 120.0, BoxLiftSuccess(release_s=0.5))
    on_table_held = box_state(box_hand_contact=True)
    assert not ev.update(on_table_held).done  # resting but never lifted
    ev.update(box_state(box_bottom_z=0.45, box_on_table=False, box_hand_contact=True))  # lifted
    assert not ev.update(dataclasses.replace(on_table_held, time_s=2.0)).done  # still held
    assert not ev.update(box_state(time_s=3.0)).done  # released: the clock starts
    v = ev.update(box_state(time_s=3.6))
    assert v.done and v.success and v.progress == 1.0 and ev.success_time_s == pytest.approx(3.6)


def test_box_dropped_and_timeouts():
    ev = ev_of("box_lift", 10.0, BoxLiftSuccess())
    v = ev.update(box_state(box_on_floor=True, box_on_table=False))
    assert v.done and not v.success and v.failure_mode == "box_dropped"
    ev = ev_of("box_lift", 10.0, BoxLiftSuccess())
    v = ev.update(box_state(time_s=10.0, box_bottom_z=0.30, box_on_table=False))
    assert v.done and not v.success and ev.timeout_mode(box_state()) == "grasp_failed"  # never lifted
    ev.update(box_state(box_bottom_z=0.45, box_on_table=False))
    assert ev.timeout_mode(box_state()) == "timeout_not_placed"


def test_wipe_evaluators():
    ev = ev_of("hold_and_wipe", 120.0)
    held = dataclasses.replace(UP, held=("board", "wiper"), ink_total=10, ink_left=3)
    assert not ev.update(held).done
    v = ev.update(dataclasses.replace(held, held=(None, "wiper")))
    assert v.done and v.failure_mode == "board_dropped"
    ev = ev_of("hold_and_wipe", 120.0)
    v = ev.update(dataclasses.replace(held, ink_left=0))
    assert v.done and v.success
    ev = ev_of("wipe_whiteboard", 120.0)
    st = dataclasses.replace(UP, ink_total=10, ink_left=10)
    assert ev.timeout_mode(st) == "grasp_failed"  # the wiper was never held
    ev.update(dataclasses.replace(st, held=(None, "wiper")))
    assert ev.timeout_mode(st, InkVisibility(0, 2, 1)) == "timeout_ink_left_occluded"
    v = ev.update(dataclasses.replace(st, wiper_on_floor=True))
    assert v.done and v.failure_mode == "grasp_failed"


def test_fell_ends_any_task():
    for kind in ("hold_and_wipe", "wipe_whiteboard", "box_lift"):
        ev = ev_of(kind, 120.0, BoxLiftSuccess())
        v = ev.update(dataclasses.replace(box_state(), pelvis_height_m=0.2, held=("board", None)))
        assert v.done and v.failure_mode == "fell"


def test_ink_visibility_modes():
    assert InkVisibility(1, 5, 5).failure_mode() == "timeout_ink_left_visible"
    assert InkVisibility(0, 1, 5).failure_mode() == "timeout_ink_left_occluded"
    assert InkVisibility(0, 0, 3).failure_mode() == "timeout_ink_left_out_of_view"


def test_wilson_interval():
    lo, hi = wilson_interval(19, 20)
    assert lo == pytest.approx(0.7639, abs=1e-3) and hi == pytest.approx(0.9911, abs=1e-3)
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-3)
    assert wilson_interval(20, 20)[1] == pytest.approx(1.0)


def test_env_reports_the_torso_resting_on_the_whiteboard():
    """TaskEnv's torso signals on the real scene: upright at reset; the trunk pushed into the board is caught."""
    import mujoco

    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv

    env = TaskEnv(load_task("wipe_whiteboard"))
    env.reset(0)
    s = env.task_state()
    assert not s.trunk_on_fixture and s.torso_up_z > 0.99 and not S.robot_fallen(s)
    # put the pelvis where the torso and head overlap the board (surface 1.44 m ahead), upright
    d = env.d
    d.qpos[0] = env.spec.scene.board_x_m - 0.06
    d.qvel[:] = 0.0
    mujoco.mj_forward(env.m, d)
    s = env.task_state()
    assert s.trunk_on_fixture and s.pelvis_up_z > 0.99 and S.robot_fallen(s)
    env.close()
