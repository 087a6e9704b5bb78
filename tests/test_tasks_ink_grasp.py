"""The ink eraser (a pressed wiper erases, a hovering or light one does not) and the weld grasp model,
on small MuJoCo models without the robot."""

import mujoco
import numpy as np
import pytest

from chip_vla.tasks import props
from chip_vla.tasks.grasp import Graspable, GraspModel
from chip_vla.tasks.ink import ERASED_RGBA, INK_RGBA, InkBoard, sample_cells
from chip_vla.tasks.spec import GraspSpec, InkSpec

CELLS = np.array([[0.0, 0.0], [0.02, 0.01], [-0.03, -0.01], [0.15, 0.10], [-0.15, -0.10]])  # last two far


def ink_world(pad_mass: float, pad_z: float, gravity: bool = True):
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    if not gravity:
        spec.option.gravity = [0, 0, 0]
    props.add_board(spec, "board", (0.4, 0.3, 0.02), [0, 0, 0.5], [1, 0, 0, 0], CELLS, 0.025)
    pad = spec.worldbody.add_body(name="wiper", pos=[0.0, 0.0, pad_z])
    pad.add_freejoint()
    pad.add_geom(name="wiper_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.045, 0.025, 0.0125], mass=pad_mass,
                 contype=1, conaffinity=3)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ink = InkBoard(m, d, props.ink_geom_ids(m, "board"), props.geom_id(m, "board_surface"),
                   props.geom_id(m, "wiper_pad"), 1.0)
    return m, d, ink


def settle(m, d, ink, seconds=0.5):
    for _ in range(int(seconds / 0.01)):
        mujoco.mj_step(m, d, nstep=5)
        ink.update()


SURFACE_Z = 0.5 + 0.01 + 0.0125  # board top + pad half thickness


def test_pressed_wiper_erases_the_cells_under_it():
    m, d, ink = ink_world(pad_mass=0.5, pad_z=SURFACE_Z + 0.001)  # 4.9 N on the board
    settle(m, d, ink)
    assert ink.last_force_n == pytest.approx(0.5 * 9.81, rel=0.05)
    assert ink.left.tolist() == [False, False, False, True, True]  # under the footprint only
    assert np.allclose(m.geom_rgba[ink.cell_geoms[0]], ERASED_RGBA)  # the cameras see it
    assert np.allclose(m.geom_rgba[ink.cell_geoms[3]], INK_RGBA)
    assert ink.fraction_erased == pytest.approx(0.6)


def test_hovering_wiper_erases_nothing():
    m, d, ink = ink_world(pad_mass=0.5, pad_z=SURFACE_Z + 0.01, gravity=False)  # 1 cm above, no contact
    settle(m, d, ink)
    assert ink.last_force_n == 0.0 and ink.n_left == len(CELLS)


def test_light_touch_below_threshold_erases_nothing():
    m, d, ink = ink_world(pad_mass=0.05, pad_z=SURFACE_Z + 0.001)  # 0.49 N < 1 N
    settle(m, d, ink)
    assert 0.3 < ink.last_force_n < 1.0
    assert ink.n_left == len(CELLS)


def test_strokes_are_seeded():
    ink = InkSpec()
    a = sample_cells(ink, np.random.default_rng(3), (0.2, 0.15))
    b = sample_cells(ink, np.random.default_rng(3), (0.2, 0.15))
    c = sample_cells(ink, np.random.default_rng(4), (0.2, 0.15))
    assert np.array_equal(a, b) and len(a) >= 3
    assert not (len(a) == len(c) and np.array_equal(a, c))
    assert np.all(np.abs(a[:, 0]) <= 0.2) and np.all(np.abs(a[:, 1]) <= 0.15)


# ----------------------------------------------------------------------------- grasp
def grasp_world(obj_mass: float, gap: float, spec_: GraspSpec):
    """A mocap 'right hand' capsule above a free object's handle (``gap`` between their surfaces)."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    for side, y in (("left", 1.0), ("right", 0.0)):
        h = spec.worldbody.add_body(name=props.hand_body(side), pos=[0, y, 0.5 + 0.02 + 0.02 + gap], mocap=True)
        h.add_geom(name=f"{side}_hand_collision", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0.04, 0],
                   quat=[0.7071, 0, 0.7071, 0], contype=2, conaffinity=1)
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.2, 0.24], pos=[0, 0, 0.24],
                            contype=1, conaffinity=3)
    obj = spec.worldbody.add_body(name="tool", pos=[0, 0, 0.5])
    obj.add_freejoint()
    obj.add_geom(name="tool_handle", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.02, 0.02], mass=obj_mass,
                 contype=1, conaffinity=3)
    eq = spec.add_equality(name="grasp_tool", type=mujoco.mjtEq.mjEQ_WELD, name1=props.hand_body("right"),
                           name2="tool", objtype=mujoco.mjtObj.mjOBJ_BODY)
    eq.active = False
    spec.add_exclude(bodyname1=props.hand_body("right"), bodyname2="tool")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    obj_ = Graspable("tool", "right", bid("tool"), [props.geom_id(m, "tool_handle")],
                     mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp_tool"))
    g = GraspModel(m, d, spec_, [obj_], (bid("left_wrist_yaw_link"), bid("right_wrist_yaw_link")),
                   ([props.geom_id(m, "left_hand_collision")], [props.geom_id(m, "right_hand_collision")]))
    return m, d, g, bid("tool")


def run(m, d, g, closure, seconds, lift_rate=0.0):
    mid = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "right_wrist_yaw_link")]
    for _ in range(int(seconds / 0.01)):
        d.mocap_pos[mid][2] += lift_rate * 0.01
        mujoco.mj_step(m, d, nstep=5)
        g.update(np.asarray(closure, float))


def test_closed_touching_hand_welds_lifts_and_releases():
    m, d, g, tool = grasp_world(0.2, 0.005, GraspSpec(touch_distance_m=0.02, break_force_n=60.0))
    run(m, d, g, [0.0, 0.3], 0.1)  # open: nothing
    assert g.holding(1) is None and d.eq_active[0] == 0
    run(m, d, g, [0.0, 0.8], 0.1)
    assert g.holding(1) == "tool" and g.grasp_vector().tolist() == [0.0, 1.0]
    z0 = d.xpos[tool][2]
    run(m, d, g, [0.0, 0.8], 1.0, lift_rate=0.2)  # lift 0.2 m
    assert d.xpos[tool][2] - z0 == pytest.approx(0.2, abs=0.02)
    run(m, d, g, [0.0, 0.8], 0.5)  # hold still
    assert g.weld_force(g.objects["tool"]) == pytest.approx(0.2 * 9.81, rel=0.15)  # it carries the weight
    run(m, d, g, [0.0, 0.2], 0.5)  # open: released, it falls back
    assert g.holding(1) is None and d.xpos[tool][2] < z0 + 0.05
    assert [e.what for e in g.state.events] == ["grasp", "release"]


def test_far_hand_does_not_grasp_and_assist_off_never_welds():
    m, d, g, _ = grasp_world(0.2, 0.05, GraspSpec(touch_distance_m=0.02))  # 5 cm gap
    run(m, d, g, [0.0, 1.0], 0.2)
    assert g.holding(1) is None
    m, d, g, _ = grasp_world(0.2, 0.005, GraspSpec(assist=False))
    run(m, d, g, [0.0, 1.0], 0.2)
    g.attach(1, "tool")
    assert g.holding(1) is None and not g.state.events


def test_weld_breaks_above_the_force_limit_and_needs_reopening():
    m, d, g, tool = grasp_world(1.0, 0.005, GraspSpec(break_force_n=5.0, break_hold_s=0.05))  # 9.8 N > 5 N
    run(m, d, g, [0.0, 1.0], 0.1)
    assert g.holding(1) == "tool"
    run(m, d, g, [0.0, 1.0], 0.6, lift_rate=0.2)
    assert g.holding(1) is None
    br = [e for e in g.state.events if e.what == "break"]
    assert len(br) == 1 and br[0].force_n > 5.0
    run(m, d, g, [0.0, 1.0], 0.3, lift_rate=-0.2)  # back down onto it, still closed: no re-grasp
    assert g.holding(1) is None and g.state.must_open[1]
    run(m, d, g, [0.0, 0.0], 0.05)
    assert not g.state.must_open[1]


def test_contact_and_weld_force_readers_match_mujoco():
    """The compiled contact-force reader and the weld-force lookup give MuJoCo's own values."""
    from chip_vla.tasks.contacts import Contacts

    m, d, ink = ink_world(0.5, SURFACE_Z - 0.002)
    settle(m, d, ink, 0.2)
    assert d.ncon > 0
    f6 = np.zeros(6)
    want = []
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, f6)
        want.append(abs(float(f6[0])))
    c = Contacts.read(m, d)
    assert c.normal_force_n == want and c.geom1 == d.contact.geom1[: d.ncon].tolist()
    m, d, g, tool = grasp_world(1.0, 0.005, GraspSpec(break_force_n=50.0))
    run(m, d, g, [0.0, 1.0], 0.1)
    run(m, d, g, [0.0, 1.0], 0.3, lift_rate=0.2)  # lifted off the table: the weld carries the 1 kg
    obj = g.objects["tool"]
    assert g.holding(1) == "tool"
    eq = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    rows = np.flatnonzero(eq & (d.efc_id[: d.nefc] == obj.eq))
    assert g.weld_force(obj) == float(np.linalg.norm(d.efc_force[rows[:3]])) > 5.0
