"""Several simulated G1s in one MuJoCo scene: the G1 of :mod:`chip_vla.runtime.g1` attached once per robot
with a name prefix (``r0_``, ``r1_``, ...), one controller each, stepping together.

Each robot is built by :func:`~chip_vla.runtime.g1.build_spec` (motors, 3-point sites, cameras, base-assist
weld), stripped of the world parts (floor, lights, scene camera) and attached to one world spec through
``MjSpec.attach(prefix=...)``, so every body, joint, site, actuator, camera and equality of robot ``i`` is
named ``r{i}_<name>`` and nothing clashes. The controllers keep working on the single-robot model
(:class:`~chip_vla.runtime.g1.G1Model`): :class:`MultiG1Sim` hands each one its robot's proprioception and
applies its motor command to that robot's 29 actuators only.

Collision filtering is the single-robot one (robot ``contype=2, conaffinity=1``; world/props ``1, 3``): the
robots collide with the floor and props, not with themselves or each other. The base assist
(:class:`~chip_vla.runtime.sim.physics.BaseAssistConfig`) is per robot, as in :class:`G1Sim`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.layout import JOINT_NAMES, POINTS
from chip_vla.runtime.control.controller import LocalController
from chip_vla.runtime.control.types import MotorCommand, Proprio
from chip_vla.runtime.g1 import (
    ASSIST_ANCHOR,
    ASSIST_WELD,
    ROOT_BODY,
    THREE_POINT_SITES,
    WORLD_CONAFFINITY,
    WORLD_CONTYPE,
    G1Model,
    G1ModelConfig,
    G1ModelError,
    Scene,
    build_spec,
    keyframe_qpos,
)
from chip_vla.runtime.sim.physics import BaseAssistConfig, SimulationError

_WORLD_PARTS = ("floor",)  # geoms of build_spec's world that the robot copies must not bring along


def robot_prefix(i: int) -> str:
    """Name prefix of robot ``i`` in a multi-robot scene."""
    return f"r{i}_"


@dataclass(frozen=True)
class RobotPlacement:
    """Where a robot starts: pelvis xy in the world [m] and heading (yaw about world z) [rad]."""

    xy: tuple[float, float]
    yaw: float = 0.0


def _robot_spec(cfg: G1ModelConfig) -> mujoco.MjSpec:
    spec = build_spec(cfg)
    for name in _WORLD_PARTS:
        spec.delete(spec.geom(name))
    for light in list(spec.lights):
        spec.delete(light)
    spec.delete(spec.camera("scene"))
    return spec


def _world_spec(cfg: G1ModelConfig) -> mujoco.MjSpec:
    """Physics options of the single-robot scene, a floor, two lights and a fixed scene camera."""
    single = build_spec(cfg)
    world = mujoco.MjSpec()
    for opt in ("timestep", "integrator", "cone", "impratio"):
        setattr(world.option, opt, getattr(single.option, opt))
    world.visual.quality.offsamples = single.visual.quality.offsamples
    world.visual.global_.offwidth = single.visual.global_.offwidth
    world.visual.global_.offheight = single.visual.global_.offheight
    world.stat.extent = 3.0
    floor = single.geom("floor")
    world.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                      rgb1=[0.32, 0.34, 0.36], rgb2=[0.42, 0.44, 0.46], width=256, height=256)
    world.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8], reflectance=0.0)
    world.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=list(floor.size), material="floor",
                             contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, condim=3,
                             friction=list(floor.friction))
    for light in single.lights:
        world.worldbody.add_light(name=light.name, pos=list(light.pos), dir=list(light.dir),
                                  diffuse=list(light.diffuse), type=light.type, castshadow=False)
    eye = np.array([0.0, -2.3, 1.6])
    world.worldbody.add_camera(name="scene", pos=eye.tolist(), fovy=55,
                               quat=_look_quat(eye, np.array([0.0, 0.0, 0.8])))
    return world


def build_multi_spec(placements: Sequence[RobotPlacement], config: G1ModelConfig | None = None,
                     scene: Scene | None = None) -> mujoco.MjSpec:
    """The world (floor, lights, scene camera, ``scene``'s props) with one prefixed G1 per placement."""
    cfg = config or G1ModelConfig()
    world = _world_spec(cfg)
    for i, pl in enumerate(placements):
        frame = world.worldbody.add_frame(pos=[pl.xy[0], pl.xy[1], 0.0],
                                          quat=[np.cos(pl.yaw / 2), 0.0, 0.0, np.sin(pl.yaw / 2)])
        world.attach(_robot_spec(cfg), frame=frame, prefix=robot_prefix(i))
    if scene is not None:
        scene.populate(world)
    return world


def _look_quat(eye: np.ndarray, target: np.ndarray) -> list[float]:
    """Camera quaternion (wxyz) looking from ``eye`` at ``target`` with world z up."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    R = np.column_stack([x, y, -fwd])
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.reshape(9))
    return q.tolist()


@dataclass
class RobotSlot:
    """Indices of one robot inside the multi-robot model."""

    prefix: str
    joint_qpos: np.ndarray  # (29,)
    joint_dof: np.ndarray  # (29,)
    actuators: np.ndarray  # (29,) actuator ids in JOINT_NAMES order
    free_qpos: int  # qpos address of the floating base (7 values)
    free_dof: int  # dof address of the floating base (6 values)
    root_body: int
    site_ids: dict[str, int]  # 3-point sites
    bodies: frozenset[int]  # every body of this robot
    weld: int  # base-assist equality id
    mocap: int  # base-assist anchor mocap id
    wrist_bodies: tuple[int, int]


def _slot(model: mujoco.MjModel, prefix: str) -> RobotSlot:
    def oid(kind, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, prefix + name)
        if i < 0:
            raise G1ModelError(f"multi-robot model has no {kind.name} {prefix + name!r}")
        return i

    jid = [oid(mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINT_NAMES]
    acts = [oid(mujoco.mjtObj.mjOBJ_ACTUATOR, j.removesuffix("_joint")) for j in JOINT_NAMES]
    root = oid(mujoco.mjtObj.mjOBJ_BODY, ROOT_BODY)
    free = int(model.body_jntadr[root])
    bodies = frozenset(b for b in range(model.nbody) if model.body(b).name.startswith(prefix))
    return RobotSlot(prefix=prefix, joint_qpos=model.jnt_qposadr[jid].copy(), joint_dof=model.jnt_dofadr[jid].copy(),
                     actuators=np.array(acts), free_qpos=int(model.jnt_qposadr[free]),
                     free_dof=int(model.jnt_dofadr[free]), root_body=root,
                     site_ids={n: oid(mujoco.mjtObj.mjOBJ_SITE, n) for n in THREE_POINT_SITES}, bodies=bodies,
                     weld=oid(mujoco.mjtObj.mjOBJ_EQUALITY, ASSIST_WELD),
                     mocap=int(model.body_mocapid[oid(mujoco.mjtObj.mjOBJ_BODY, ASSIST_ANCHOR)]),
                     wrist_bodies=(oid(mujoco.mjtObj.mjOBJ_BODY, "left_wrist_yaw_link"),
                                   oid(mujoco.mjtObj.mjOBJ_BODY, "right_wrist_yaw_link")))


class MultiG1Sim:
    """Physics of several G1s in one scene; each robot's motor command drives its own 29 actuators."""

    def __init__(self, model: mujoco.MjModel, placements: Sequence[RobotPlacement], keyframe: str = "knees_bent",
                 assist: BaseAssistConfig | None = None, assist_release_ramp_s: float = 0.0):
        self.m = model
        self.d = mujoco.MjData(model)
        self.placements = tuple(placements)
        self.slots = [_slot(model, robot_prefix(i)) for i in range(len(placements))]
        self.assist_cfg = assist or BaseAssistConfig()
        # mode 'walk': > 0 lets the band go gradually over this long after its release time (its solref time
        # constant grows geometrically to 25x, i.e. the stiffness falls 625x, then it is off); 0: off at once
        self.release_ramp_s = float(assist_release_ramp_s)
        self.assist_active = [False] * len(self.slots)
        self._last_motion_t = [-1e9] * len(self.slots)
        self._coupling: list[list] = [[] for _ in self.slots]
        self._ctrl0 = np.zeros(model.nu)
        for s in self.slots:
            model.eq_solref[s.weld] = [self.assist_cfg.timeconst, 1.0]
        self.home_qpos = model.qpos0.copy()
        kq = keyframe_qpos(keyframe)
        for s, pl in zip(self.slots, self.placements, strict=True):
            c, sn = np.cos(pl.yaw / 2), np.sin(pl.yaw / 2)
            self.home_qpos[s.free_qpos:s.free_qpos + 3] = [pl.xy[0], pl.xy[1], kq[2]]
            self.home_qpos[s.free_qpos + 3:s.free_qpos + 7] = [c, 0.0, 0.0, sn]
            self.home_qpos[s.joint_qpos] = kq[7:]
        self.reset()

    @property
    def n_robots(self) -> int:
        return len(self.slots)

    @property
    def time(self) -> float:
        return float(self.d.time)

    def reset(self, qpos: np.ndarray | None = None) -> None:
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:] = self.home_qpos if qpos is None else qpos
        for i, s in enumerate(self.slots):
            self.d.eq_active[s.weld] = 0
            self.assist_active[i] = False
            self._last_motion_t[i] = -1e9
            self._coupling[i] = []
        mujoco.mj_forward(self.m, self.d)

    def proprio(self, i: int) -> Proprio:
        s, d = self.slots[i], self.d
        fq, fd = s.free_qpos, s.free_dof
        return Proprio(q=d.qpos[s.joint_qpos].copy(), dq=d.qvel[s.joint_dof].copy(),
                       base_pos=d.qpos[fq:fq + 3].copy(), base_quat=d.qpos[fq + 3:fq + 7].copy(),
                       base_linvel=d.qvel[fd:fd + 3].copy(), base_angvel=d.qvel[fd + 3:fd + 6].copy(),
                       time=float(d.time))

    def three_point_w(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Measured 3-point poses of robot ``i`` in the world: pos (3, 3), rot (3, 3, 3)."""
        s, d = self.slots[i], self.d
        return (np.stack([d.site_xpos[s.site_ids[n]].copy() for n in POINTS]),
                np.stack([d.site_xmat[s.site_ids[n]].reshape(3, 3).copy() for n in POINTS]))

    def apply(self, i: int, cmd: MotorCommand) -> None:
        """Robot ``i``'s 29 motor channels: tau = kp (q - q_m) + kd (dq - dq_m) + tau_ff (+ coupling)."""
        s = self.slots[i]
        self.m.actuator_biasprm[s.actuators, 1] = -cmd.kp
        self.m.actuator_biasprm[s.actuators, 2] = -cmd.kd
        self._ctrl0[s.actuators] = cmd.kp * cmd.q + cmd.kd * cmd.dq + cmd.tau
        self.d.ctrl[s.actuators] = self._ctrl0[s.actuators]
        blocks = []
        for idx, C, E in cmd.coupling or ():
            idx = np.asarray(idx)
            blocks.append((s.actuators[idx], C, E, cmd.q[idx].copy(), cmd.dq[idx].copy(), s.joint_qpos[idx],
                           s.joint_dof[idx]))
        self._coupling[i] = blocks

    def set_assist_target(self, i: int, root_pos_w: np.ndarray, root_yaw: float, active: bool) -> None:
        """Robot ``i``'s base assist (same semantics as :meth:`G1Sim.set_assist_target`)."""
        s, d, mode = self.slots[i], self.d, self.assist_cfg.mode
        if active:
            self._last_motion_t[i] = float(d.time)
        on = mode == "hold" or (mode == "walk" and float(d.time) - self._last_motion_t[i] <= self.assist_cfg.release_after_s)
        if mode == "walk" and self.release_ramp_s > 0:
            since = float(d.time) - self._last_motion_t[i] - self.assist_cfg.release_after_s  # > 0: past the release
            on = since <= self.release_ramp_s
            tc = self.assist_cfg.timeconst * 25.0 ** float(np.clip(since / self.release_ramp_s, 0.0, 1.0))
            self.m.eq_solref[s.weld, 0] = tc
        if on and not self.assist_active[i]:
            d.mocap_pos[s.mocap] = d.xpos[s.root_body]
            d.mocap_quat[s.mocap] = d.xquat[s.root_body]
            self.m.eq_data[s.weld, 0:10] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0]
        if on and mode == "walk":
            d.mocap_pos[s.mocap] = root_pos_w
            d.mocap_quat[s.mocap] = [np.cos(root_yaw / 2), 0, 0, np.sin(root_yaw / 2)]
        d.eq_active[s.weld] = int(on)
        self.assist_active[i] = on

    def step(self, n: int = 1) -> None:
        """``n`` physics steps with the current commands (joint coupling every step); raise on divergence."""
        d = self.d
        blocks = [b for bl in self._coupling for b in bl]
        for _ in range(n):
            for acts, C, E, q0, dq0, qadr, dadr in blocks:
                d.ctrl[acts] = self._ctrl0[acts] + C @ (q0 - d.qpos[qadr]) + E @ (dq0 - d.qvel[dadr])
            mujoco.mj_step(self.m, d)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))) or int(
                d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > 0:
            raise SimulationError(f"multi-robot simulation diverged at t={d.time:.3f} s; the trial cannot continue")

    def contact_force(self, bodies_a: frozenset[int] | set[int], bodies_b: frozenset[int] | set[int]) -> float:
        """Sum of normal contact forces [N] between geoms of ``bodies_a`` and ``bodies_b``."""
        total, f6 = 0.0, np.zeros(6)
        gb = self.m.geom_bodyid
        for k in range(self.d.ncon):
            c = self.d.contact[k]
            b1, b2 = gb[c.geom1], gb[c.geom2]
            if (b1 in bodies_a and b2 in bodies_b) or (b2 in bodies_a and b1 in bodies_b):
                mujoco.mj_contactForce(self.m, self.d, k, f6)
                total += abs(f6[0])
        return total


class MultiControlLoop:
    """One :class:`LocalController` per robot, stepped together one control period at a time."""

    def __init__(self, sim: MultiG1Sim, controllers: Sequence[LocalController], g1: G1Model):
        if len(controllers) != sim.n_robots:
            raise G1ModelError(f"MultiControlLoop: {len(controllers)} controllers for {sim.n_robots} robots")
        self.sim = sim
        self.controllers = list(controllers)
        dts = {c.control_dt for c in controllers}
        if len(dts) != 1:
            raise G1ModelError(f"MultiControlLoop: the controllers' control_dt differ ({sorted(dts)}); use one rate")
        self.substeps = max(1, int(round(dts.pop() / sim.m.opt.timestep)))
        self.g1 = g1

    @property
    def control_dt(self) -> float:
        return self.substeps * float(self.sim.m.opt.timestep)

    def reset(self) -> None:
        self.sim.reset()
        for i, c in enumerate(self.controllers):
            c.reset(self.sim.proprio(i))

    def step(self, step_fns: Sequence) -> None:
        """``step_fns[i](controller, proprio) -> MotorCommand`` for each robot, then the physics substeps."""
        for i, (c, fn) in enumerate(zip(self.controllers, step_fns, strict=True)):
            mc = fn(c, self.sim.proprio(i))
            diag = c.diag
            if diag is not None and diag.planner is not None:
                self.sim.set_assist_target(i, diag.planner.root_pos_w, diag.planner.root_yaw_w, diag.planner.stepping)
            self.sim.apply(i, mc)
        self.sim.step(self.substeps)

