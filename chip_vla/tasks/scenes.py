"""Seeded task scenes: what each task adds to the G1 world, and where things are at reset.

One class per task kind, each a :class:`chip_vla.runtime.g1.Scene`: the constructor samples the
layout from the task spec and the seed (same seed → same layout, masses, start pose), ``populate``
adds the props, and the env asks it for the initial qpos, the graspables and the ink.

World frame: z up; the robot starts at the origin facing +x (``wipe_whiteboard``: set back along -x).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.runtime.g1 import G1Model, Scene, add_free_box, add_static_box
from chip_vla.tasks import props
from chip_vla.tasks.grasp import Graspable
from chip_vla.tasks.ink import InkBoard, sample_cells
from chip_vla.tasks.spec import BoxLiftSpec, HoldAndWipeSpec, TaskSpec, WipeWhiteboardSpec


def mass_colour(mass: float, lo: float, hi: float) -> tuple[float, float, float, float]:
    """Box colour by mass, as an operator judges weight by eye: pale yellow (light) -> dark red (heavy)."""
    s = float(np.clip((mass - lo) / max(hi - lo, 1e-9), 0.0, 1.0))
    light, heavy = np.array([0.95, 0.85, 0.45]), np.array([0.45, 0.08, 0.05])
    r, g, b = (1 - s) * light + s * heavy
    return (float(r), float(g), float(b), 1.0)


def arm_pose_for(g1: G1Model, wrist_pos_r: np.ndarray, iterations: int = 300) -> np.ndarray:
    """Joint positions (29) whose arms reach ``wrist_pos_r`` (2, 3, root frame), legs/waist as the keyframe."""
    from chip_vla.runtime.control.kinematics import IKConfig, IKTargets, ReferenceIK

    q0 = g1.home_qpos[g1.joint_qpos]
    ik = ReferenceIK(g1, q0, IKConfig(wrist_rot_weight=0.0, iterations=4))
    head_p, head_R = ik.pose_r(ik.site["head"])
    feet = [ik.pose_r(f) for f in ik.foot]
    t = IKTargets(head_pos=head_p, head_rot=head_R, wrist_pos=np.asarray(wrist_pos_r, float),
                  wrist_rot=np.stack([ik.pose_r(ik.site[n])[1] for n in ("left_wrist", "right_wrist")]),
                  foot_pos=np.stack([f[0] for f in feet]), foot_rot=np.stack([f[1] for f in feet]))
    for _ in range(iterations):
        q = ik.solve(t)
    return q


class TaskScene(Scene):
    """Base: a seeded layout plus the hooks the env uses."""

    def __init__(self, spec: TaskSpec, seed: int):
        self.spec = spec
        self.seed = int(seed)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5CE7E]))

    def initial_qpos(self, g1: G1Model) -> np.ndarray:
        return g1.home_qpos.copy()

    def graspables(self, g1: G1Model) -> list[Graspable]:
        return []

    def in_hand_at_reset(self) -> list[tuple[int, str]]:
        """(hand, object) pairs welded at reset."""
        return []

    def ink_board(self, g1: G1Model, data: mujoco.MjData, threshold_n: float) -> InkBoard | None:
        return None

    def layout_dict(self) -> dict:
        return dataclasses.asdict(self.layout)  # type: ignore[attr-defined]


def _graspable(g1: G1Model, name: str, side: str, handle_geoms: list[str]) -> Graspable:
    m = g1.model
    return Graspable(name=name, hand=side, body=g1.body(name),
                     handle_geoms=[props.geom_id(m, n) for n in handle_geoms],
                     eq=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, props.weld_name(name)))


# ----------------------------------------------------------------------------- box_lift
@dataclass(frozen=True)
class BoxLayout:
    box_size: tuple[float, float, float]  # full sizes x, y, z [m]
    box_mass: float
    box_xy: tuple[float, float]
    stand_height: float
    table_height: float
    table_center: tuple[float, float]
    table_half: tuple[float, float]
    box_rgba: tuple[float, float, float, float]


class BoxLiftScene(TaskScene):
    def __init__(self, spec: BoxLiftSpec, seed: int):
        super().__init__(spec, seed)
        s, r = spec.scene, self.rng
        size = tuple(s.box_size_m.sample(r) for _ in range(3))
        mass = s.box_mass_kg.sample(r)
        self.layout = BoxLayout(box_size=size, box_mass=mass, box_xy=(s.box_rear_x_m.sample(r) + size[0] / 2, 0.0),
                                stand_height=s.stand_height_m.sample(r), table_height=s.table_height_m.sample(r),
                                table_center=s.table_center_m, table_half=s.table_half_m,
                                box_rgba=mass_colour(mass, *s.mass_colour_range_kg))

    def populate(self, spec: mujoco.MjSpec) -> None:
        L, s = self.layout, self.spec.scene
        x, y = L.box_xy
        add_static_box(spec, "stand", [s.stand_half_m, s.stand_half_m, L.stand_height / 2], [x, y, L.stand_height / 2],
                       rgba=(0.35, 0.38, 0.42, 1))
        half = [v / 2 for v in L.box_size]
        add_free_box(spec, "box", half, [x, y, L.stand_height + half[2] + 0.0005], L.box_mass, rgba=L.box_rgba,
                     friction=s.box_friction)
        tx, ty = L.table_center
        add_static_box(spec, "table", [L.table_half[0], L.table_half[1], L.table_height / 2],
                       [tx, ty, L.table_height / 2], rgba=(0.55, 0.42, 0.30, 1))


# ----------------------------------------------------------------------------- hold_and_wipe
@dataclass(frozen=True)
class HoldWipeLayout:
    board_mass: float
    wiper_mass: float
    hold_pos_r: tuple[float, float, float]  # left wrist, root frame, at reset
    wipe_start_r: tuple[float, float, float]  # right wrist, root frame, at reset
    board_tilt: float
    cells_uv: tuple[tuple[float, float], ...]


class HoldAndWipeScene(TaskScene):
    """A small board in the left hand, a wiper in the right: **both in hand at reset** (welded).

    The robot starts with its arms at the hold pose (joint positions from a kinematic IK), the board's
    handle in the left fist and the board surface tilted toward the head cameras; the wiper's handle in
    the right fist, its pad parallel to the board and a few centimetres above it. The episode starts
    there: a policy must keep the left hand closed and stiff (the weld breaks or is released otherwise).
    """

    def __init__(self, spec: HoldAndWipeSpec, seed: int):
        super().__init__(spec, seed)
        s, r = spec.scene, self.rng
        j = np.array([s.hold_jitter_m.sample(r) for _ in range(3)])
        bx, by, _ = s.board_size_m
        cells = sample_cells(s.ink, r, (bx / 2, by / 2))
        self.layout = HoldWipeLayout(
            board_mass=s.board_mass_kg.sample(r), wiper_mass=s.wiper.mass_kg.sample(r),
            hold_pos_r=tuple(float(v) for v in np.asarray(s.hold_pos_m) + j),
            wipe_start_r=tuple(float(v) for v in np.asarray(s.hold_pos_m) + j + np.array([0.02, -0.32, 0.10])),
            board_tilt=s.board_tilt_rad.sample(r), cells_uv=tuple(map(tuple, cells.tolist())))
        self._board_pose: tuple[np.ndarray, np.ndarray] | None = None

    def populate(self, spec: mujoco.MjSpec) -> None:
        s, L = self.spec.scene, self.layout
        # placed far away here; initial_qpos puts both in the hands
        props.add_board(spec, "board", s.board_size_m, [5.0, 0.0, 0.5], [1, 0, 0, 0], np.array(L.cells_uv),
                        s.ink.cell_size_m, mass=L.board_mass)
        b = spec.body("board")
        hx, hy, hz = s.handle_size_m
        b.add_geom(name="board_handle", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx / 2, hy / 2, hz / 2],
                   pos=[0.0, s.board_size_m[1] / 2 + hy / 2, 0.0], rgba=[0.2, 0.2, 0.22, 1], mass=0.02,
                   contype=1, conaffinity=3)
        props.make_graspable(spec, "board", "left")
        props.add_wiper(spec, "wiper", s.wiper, L.wiper_mass, [5.0, 1.0, 0.5], [1, 0, 0, 0])
        props.make_graspable(spec, "wiper", "right")

    def initial_qpos(self, g1: G1Model) -> np.ndarray:
        s, L = self.spec.scene, self.layout
        m = g1.model
        qpos = g1.home_qpos.copy()
        q = arm_pose_for(g1, np.array([L.hold_pos_r, L.wipe_start_r]))
        qpos[g1.joint_qpos] = q
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        # board: handle centre at the left hand capsule's centre; v axis = world +y, normal tilted to the robot
        cap = d.geom_xpos[props.geom_id(m, "left_hand_collision")]
        th = L.board_tilt
        n = np.array([-np.sin(th), 0.0, np.cos(th)])
        v = np.array([0.0, 1.0, 0.0])
        u = np.cross(v, n)
        board_c = cap - v * (s.board_size_m[1] / 2 + s.handle_size_m[1] / 2)
        board_q = props.quat_from_axes(u, v)
        # wiper: pad parallel to the board, erasing face (local -z) toward it; handle at the right capsule
        capr = d.geom_xpos[props.geom_id(m, "right_hand_collision")]
        wq = props.quat_from_axes(v, -u)  # local x along the board's v, y along -u -> local z = n
        Rw = np.empty(9)
        mujoco.mju_quat2Mat(Rw, wq)
        wiper_c = capr - Rw.reshape(3, 3) @ props.handle_center_local(s.wiper)
        for name, p, quat in (("board", board_c, board_q), ("wiper", wiper_c, wq)):
            adr = m.jnt_qposadr[m.body_jntadr[g1.body(name)]]
            qpos[adr:adr + 3] = p
            qpos[adr + 3:adr + 7] = quat
        return qpos

    def graspables(self, g1: G1Model) -> list[Graspable]:
        return [_graspable(g1, "board", "left", ["board_handle"]), _graspable(g1, "wiper", "right", ["wiper_handle"])]

    def in_hand_at_reset(self) -> list[tuple[int, str]]:
        return [(0, "board"), (1, "wiper")]

    def ink_board(self, g1: G1Model, data: mujoco.MjData, threshold_n: float) -> InkBoard:
        m = g1.model
        return InkBoard(m, data, props.ink_geom_ids(m, "board"), props.geom_id(m, "board_surface"),
                        props.geom_id(m, "wiper_pad"), threshold_n)


# ----------------------------------------------------------------------------- wipe_whiteboard
@dataclass(frozen=True)
class WipeLayout:
    start_xy: tuple[float, float]
    wiper_mass: float
    wiper_y: float
    cells_uv: tuple[tuple[float, float], ...]


class WipeWhiteboardScene(TaskScene):
    """A large whiteboard fixed ahead (surface facing -x), a wiper on a tray on the board, text in ink cells.

    Board surface coordinates: u = world -y (the robot's right), v = world +z, origin at the board centre.
    The wiper stands on the tray with its pad against the board and its handle toward the robot.
    """

    def __init__(self, spec: WipeWhiteboardSpec, seed: int):
        super().__init__(spec, seed)
        s, r = spec.scene, self.rng
        work_x = s.board_x_m - spec.expert.work_distance_m
        start = (work_x - s.start_back_m.sample(r), s.start_lateral_m.sample(r))
        cells = sample_cells(s.ink, r, (s.board_size_m[0] / 2, s.board_size_m[1] / 2))
        self.layout = WipeLayout(start_xy=start, wiper_mass=s.wiper.mass_kg.sample(r), wiper_y=s.wiper_y_m.sample(r),
                                 cells_uv=tuple(map(tuple, cells.tolist())))

    @property
    def board_center_w(self) -> np.ndarray:
        s = self.spec.scene
        return np.array([s.board_x_m + 0.01, 0.0, s.board_bottom_m + s.board_size_m[1] / 2])

    def populate(self, spec: mujoco.MjSpec) -> None:
        s, L = self.spec.scene, self.layout
        W, H = s.board_size_m
        q = props.quat_from_axes([0, -1, 0], [0, 0, 1])  # u = -y, v = +z, normal = -x
        props.add_board(spec, "board", (W, H, 0.02), self.board_center_w.tolist(), q.tolist(),
                        np.array(L.cells_uv), s.ink.cell_size_m)
        ledge_t = 0.02
        add_static_box(spec, "ledge", [s.ledge_depth_m / 2, W / 2, ledge_t / 2],
                       [s.board_x_m - s.ledge_depth_m / 2, 0.0, s.board_bottom_m - ledge_t / 2], rgba=(0.6, 0.6, 0.62, 1))
        # the wiper's tray: a short shelf on the board at a comfortable height (not the low ledge)
        add_static_box(spec, "tray", [s.ledge_depth_m / 2, s.tray_half_width_m, ledge_t / 2],
                       [s.board_x_m - s.ledge_depth_m / 2, L.wiper_y, s.tray_height_m - ledge_t / 2],
                       rgba=(0.6, 0.6, 0.62, 1))
        add_static_box(spec, "board_stand", [0.04, 0.3, s.board_bottom_m / 2 - 0.01],
                       [s.board_x_m + 0.05, 0.0, s.board_bottom_m / 2 - 0.01], rgba=(0.4, 0.4, 0.42, 1))
        w = s.wiper
        wq = props.quat_from_axes([0, -1, 0], [0, 0, 1])  # pad local x = -y, y = up -> z = -x (toward the robot)
        pos = [s.board_x_m - w.pad_size_m[2] / 2 - 0.001, L.wiper_y, s.tray_height_m + w.pad_size_m[1] / 2 + 0.001]
        props.add_wiper(spec, "wiper", w, L.wiper_mass, pos, wq.tolist())
        props.make_graspable(spec, "wiper", "right")

    def initial_qpos(self, g1: G1Model) -> np.ndarray:
        qpos = g1.home_qpos.copy()
        qpos[0:2] = self.layout.start_xy
        return qpos

    def graspables(self, g1: G1Model) -> list[Graspable]:
        return [_graspable(g1, "wiper", "right", ["wiper_handle"])]

    def ink_board(self, g1: G1Model, data: mujoco.MjData, threshold_n: float) -> InkBoard:
        m = g1.model
        return InkBoard(m, data, props.ink_geom_ids(m, "board"), props.geom_id(m, "board_surface"),
                        props.geom_id(m, "wiper_pad"), threshold_n)
