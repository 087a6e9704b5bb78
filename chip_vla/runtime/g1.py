"""The simulated Unitree G1: mjlab's MJCF + meshes + actuator constants, made into a chip_vla scene.

What this module adds to ``mjlab.asset_zoo.robots.unitree_g1`` (which ships no actuators and no
floor):

* 29 ``general`` actuators in :data:`chip_vla.layout.JOINT_NAMES` order, each a motor-level
  PD+feed-forward channel ``tau = ctrl - kp*q - kd*qdot`` whose ``kp``/``kd`` the runtime sets every
  control step (like the G1's own motor drivers: ``kp*(q_des-q) + kd*(dq_des-dq) + tau_ff``);
  ``forcerange`` is the motor's effort limit. ``kd`` is integrated implicitly (``implicitfast``).
* joint armature from mjlab's reflected-inertia constants (without it the model is unstable);
* the three SONIC/CHIP 3-point sites ``head``, ``left_wrist``, ``right_wrist`` (DESIGN.md);
* the binocular head cameras ``left``/``right`` and a ``scene`` camera;
* a floor, lights, and a :class:`Scene` hook through which tasks add props.

Collision filtering: robot geoms use ``contype=2, conaffinity=1`` and world/props
``contype=1, conaffinity=3``, so the robot collides with the world and props but not with itself.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.mesh_cache import decimated_mesh_dir

# ----------------------------------------------------------------------------- 3-point sites
# Offsets of SONIC/CHIP (GR00T-WholeBodyControl, gear_sonic motion command), body frame [m].
THREE_POINT_SITES: dict[str, tuple[str, tuple[float, float, float]]] = {
    "head": ("torso_link", (0.0, 0.0, 0.35)),
    "left_wrist": ("left_wrist_yaw_link", (0.18, -0.025, 0.0)),
    "right_wrist": ("right_wrist_yaw_link", (0.18, 0.025, 0.0)),
}
ROOT_BODY = "pelvis"
ASSIST_ANCHOR = "base_assist_anchor"
ASSIST_WELD = "base_assist"

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3


class G1ModelError(ChipRuntimeError, ValueError):
    """Bad model configuration or an unknown site/joint/body name."""


@dataclass(frozen=True)
class MotorSpec:
    """Per-joint motor constants from mjlab (reflected inertia, gains at 10 Hz / zeta 2, effort)."""

    armature: float  # [kg m^2]
    kp: float  # [N m / rad]  = armature * (2 pi 10)^2
    kd: float  # [N m s / rad] = 2 * 2 * armature * (2 pi 10)
    effort_limit: float  # [N m]
    velocity_limit: float  # [rad/s]


@functools.cache
def mjlab_g1():
    """Import mjlab's G1 constants once (the import pulls in warp: ~4 s)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from mjlab.asset_zoo.robots.unitree_g1 import g1_constants

    return g1_constants


@functools.cache
def motor_specs() -> tuple[MotorSpec, ...]:
    """Motor constants for every joint in :data:`JOINT_NAMES` order, from mjlab's G1 articulation."""
    import re

    g = mjlab_g1()
    vel_limits = {
        id(g.G1_ACTUATOR_5020): g.ACTUATOR_5020.velocity_limit,
        id(g.G1_ACTUATOR_7520_14): g.ACTUATOR_7520_14.velocity_limit,
        id(g.G1_ACTUATOR_7520_22): g.ACTUATOR_7520_22.velocity_limit,
        id(g.G1_ACTUATOR_4010): g.ACTUATOR_4010.velocity_limit,
        id(g.G1_ACTUATOR_WAIST): g.ACTUATOR_5020.velocity_limit,
        id(g.G1_ACTUATOR_ANKLE): g.ACTUATOR_5020.velocity_limit,
    }
    out = []
    for j in JOINT_NAMES:
        match = [a for a in g.G1_ARTICULATION.actuators if any(re.fullmatch(e, j) for e in a.target_names_expr)]
        if len(match) != 1:
            raise G1ModelError(f"joint {j!r} matched {len(match)} mjlab actuator groups; expected exactly one")
        a = match[0]
        out.append(MotorSpec(float(a.armature), float(a.stiffness), float(a.damping), float(a.effort_limit),
                             float(vel_limits[id(a)])))
    return tuple(out)


def keyframe_qpos(name: str = "knees_bent") -> np.ndarray:
    """Full qpos (36) of one of mjlab's G1 keyframes: ``home`` or ``knees_bent``."""
    import re

    g = mjlab_g1()
    keys = {"home": g.HOME_KEYFRAME, "knees_bent": g.KNEES_BENT_KEYFRAME}
    if name not in keys:
        raise G1ModelError(f"unknown keyframe {name!r}; keyframes are: {', '.join(keys)}")
    k = keys[name]
    q = np.zeros(7 + len(JOINT_NAMES))
    q[0:3] = k.pos
    q[3] = 1.0
    for i, j in enumerate(JOINT_NAMES):
        for expr, v in k.joint_pos.items():
            if re.fullmatch(expr, j):
                q[7 + i] = v
    return q


def xyaxes_to_quat(xyaxes: Sequence[float]) -> np.ndarray:
    """MJCF ``xyaxes`` (frame x and y axes) -> quaternion wxyz."""
    x = np.asarray(xyaxes[0:3], float)
    y = np.asarray(xyaxes[3:6], float)
    x /= np.linalg.norm(x)
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    R = np.column_stack([x, y, np.cross(x, y)])
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.reshape(9))
    return q


def euler_to_quat(euler: Sequence[float]) -> np.ndarray:
    """Intrinsic xyz Euler angles [rad] (MJCF default ``eulerseq``) -> quaternion wxyz."""
    q = np.array([1.0, 0, 0, 0])
    for axis, a in zip(np.eye(3), euler, strict=True):
        qa = np.empty(4)
        mujoco.mju_axisAngle2Quat(qa, axis, float(a))
        out = np.empty(4)
        mujoco.mju_mulQuat(out, q, qa)
        q = out
    return q


# ----------------------------------------------------------------------------- cameras
@dataclass(frozen=True)
class StereoCameraConfig:
    """The binocular egocentric pair (OAK-D W-like) on the head."""

    width: int = 128  # image width [px]
    height: int = 128  # image height [px]
    fovy_deg: float = 90.0  # vertical field of view [deg]
    baseline_m: float = 0.075  # distance between the two optical centres [m]
    pitch_down_deg: float = 50.0  # pitch below the torso's horizontal [deg]
    pos_in_torso: tuple[float, float, float] = (0.08, 0.0, 0.43)  # midpoint of the pair, torso frame [m]

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise G1ModelError(f"StereoCameraConfig.width/height must be >= 8, got {self.width}x{self.height}")
        if not 10.0 <= self.fovy_deg <= 170.0:
            raise G1ModelError(f"StereoCameraConfig.fovy_deg must be in [10, 170], got {self.fovy_deg}")

    def intrinsics(self) -> dict[str, float]:
        """Pinhole intrinsics [px] of each camera (square pixels)."""
        fy = 0.5 * self.height / np.tan(np.deg2rad(self.fovy_deg) / 2)
        return {"fx": float(fy), "fy": float(fy), "cx": self.width / 2, "cy": self.height / 2,
                "width": self.width, "height": self.height}

    def xyaxes(self) -> tuple[float, ...]:
        th = np.deg2rad(self.pitch_down_deg)
        return (0.0, -1.0, 0.0, float(np.sin(th)), 0.0, float(np.cos(th)))


# ----------------------------------------------------------------------------- scene hook
class Scene:
    """What a task adds to the world. Override :meth:`populate`; call the ``add_*`` helpers."""

    def populate(self, spec: mujoco.MjSpec) -> None:  # pragma: no cover - interface
        """Add bodies/geoms/sites to ``spec.worldbody``."""


def add_static_box(spec: mujoco.MjSpec, name: str, size: Sequence[float], pos: Sequence[float],
                   rgba: Sequence[float] = (0.8, 0.8, 0.8, 1), friction: float = 0.8,
                   euler: Sequence[float] = (0, 0, 0)) -> mujoco.MjsBody:
    """A fixed box (half sizes ``size``) in the world; returns its body."""
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=euler_to_quat(euler).tolist())
    body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size), rgba=list(rgba),
                  friction=[friction, 0.005, 0.0001], contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    return body


def add_free_box(spec: mujoco.MjSpec, name: str, size: Sequence[float], pos: Sequence[float], mass: float,
                 rgba: Sequence[float] = (0.8, 0.5, 0.2, 1), friction: float = 1.0) -> mujoco.MjsBody:
    """A free-floating box of ``mass`` kg (half sizes ``size``); returns its body."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size), rgba=list(rgba),
                  mass=mass, friction=[friction, 0.005, 0.0001], condim=4,
                  contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    return body


# ----------------------------------------------------------------------------- model config
@dataclass(frozen=True)
class G1ModelConfig:
    """How the G1 scene is compiled."""

    timestep: float = 0.002  # physics dt [s]; 0.002 keeps the stiff wrist mode stable (REFERENCES.md)
    cameras: StereoCameraConfig = field(default_factory=StereoCameraConfig)
    visual_max_faces: int | None = 2000  # decimate each visual mesh to at most this many faces (None: full)
    hand_friction: float = 1.5  # sliding friction of the hand/wrist collision geoms (box lift is by friction)
    foot_friction: float = 1.0
    offscreen_samples: int = 0  # MSAA samples of the offscreen buffer (0 is ~2x faster)
    keyframe: str = "knees_bent"
    # Foot collision: mjlab models each sole with 7 capsules (28 contacts standing: ~70 % of the
    # physics cost). "outline" keeps the two outer capsules per foot (same sole outline, 8 contacts).
    foot_collision: str = "outline"

    def __post_init__(self) -> None:
        if not 0.0005 <= self.timestep <= 0.005:
            raise G1ModelError(f"G1ModelConfig.timestep must be in [0.0005, 0.005] s, got {self.timestep}")
        if self.foot_collision not in ("full", "outline"):
            raise G1ModelError(f"G1ModelConfig.foot_collision must be 'full' or 'outline', got {self.foot_collision!r}")
        if self.visual_max_faces is not None and self.visual_max_faces < 100:
            raise G1ModelError(f"G1ModelConfig.visual_max_faces must be >= 100 or None, got {self.visual_max_faces}")


@dataclass
class G1Model:
    """A compiled G1 scene plus the indices the runtime needs."""

    model: mujoco.MjModel
    config: G1ModelConfig
    joint_qpos: np.ndarray  # (29,) qpos address of each joint
    joint_dof: np.ndarray  # (29,) dof address of each joint
    site_ids: dict[str, int]  # 3-point sites
    root_body: int
    motors: tuple[MotorSpec, ...]
    home_qpos: np.ndarray  # (nq,) initial qpos incl. props

    def site(self, name: str) -> int:
        if name not in self.site_ids:
            raise G1ModelError(f"unknown site {name!r}; sites are: {', '.join(self.site_ids)}")
        return self.site_ids[name]

    def joint_index(self, name: str) -> int:
        if name not in JOINT_NAMES:
            raise G1ModelError(f"unknown joint {name!r}; joints are: {', '.join(JOINT_NAMES)}")
        return JOINT_NAMES.index(name)

    def body(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            names = [self.model.body(k).name for k in range(self.model.nbody)]
            raise G1ModelError(f"unknown body {name!r}; bodies are: {', '.join(names)}")
        return i


def build_spec(config: G1ModelConfig | None = None, scene: Scene | None = None) -> mujoco.MjSpec:
    """The MjSpec of the G1 scene (before compilation); tasks may edit it further."""
    cfg = config or G1ModelConfig()
    g = mjlab_g1()
    spec = mujoco.MjSpec.from_file(str(g.G1_XML))
    src_meshdir = Path(g.G1_XML).parent / "assets"
    if cfg.visual_max_faces is not None:
        spec.meshdir = str(decimated_mesh_dir(src_meshdir, cfg.visual_max_faces))
    else:
        spec.meshdir = str(src_meshdir)
    spec.option.timestep = cfg.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0  # firmer friction for grasping by friction alone
    spec.visual.quality.offsamples = cfg.offscreen_samples
    spec.visual.global_.offwidth = max(640, cfg.cameras.width)
    spec.visual.global_.offheight = max(480, cfg.cameras.height)
    spec.stat.extent = 2.0

    # robot collision geoms: collide with the world, not with each other
    for geom in spec.geoms:
        if geom.name.endswith("_collision"):
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
            if "foot" in geom.name:
                if cfg.foot_collision == "outline" and not geom.name.endswith(("foot2_collision", "foot6_collision")):
                    geom.contype = geom.conaffinity = 0
                    continue
                geom.condim = 3
                geom.friction = [cfg.foot_friction, 0.005, 0.0001]
            elif "hand" in geom.name or "wrist" in geom.name:
                geom.condim = 4
                geom.friction = [cfg.hand_friction, 0.02, 0.0001]
            else:
                geom.condim = 3

    motors = motor_specs()
    for j, m in zip(JOINT_NAMES, motors, strict=True):
        joint = spec.joint(j)
        if joint is None:
            raise G1ModelError(f"mjlab's G1 MJCF has no joint {j!r}")
        joint.armature = m.armature
        act = spec.add_actuator(name=j.removesuffix("_joint"), target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = 1.0
        act.biasprm[1] = -m.kp
        act.biasprm[2] = -m.kd
        act.forcelimited = True
        act.forcerange = [-m.effort_limit, m.effort_limit]
        act.ctrllimited = False

    for name, (body, off) in THREE_POINT_SITES.items():
        spec.body(body).add_site(name=name, pos=list(off), size=[0.012, 0.012, 0.012],
                                 rgba=[1, 0.2, 0.2, 0.6], group=4)

    torso = spec.body("torso_link")
    cam = cfg.cameras
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        p = np.asarray(cam.pos_in_torso) + np.array([0.0, sgn * cam.baseline_m / 2, 0.0])
        torso.add_camera(name=side, pos=p.tolist(), fovy=cam.fovy_deg, quat=xyaxes_to_quat(cam.xyaxes()).tolist())

    # world: floor, lights, scene camera
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.32, 0.34, 0.36], rgb2=[0.42, 0.44, 0.46], width=256, height=256)
    spec.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8], reflectance=0.0)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.05], material="floor",
                            contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, condim=3,
                            friction=[1.0, 0.005, 0.0001])
    spec.worldbody.add_light(name="sun", pos=[0.5, -1.0, 4.0], dir=[0, 0.2, -1], diffuse=[0.8, 0.8, 0.8],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False)
    spec.worldbody.add_light(name="fill", pos=[-2.0, 2.0, 3.0], dir=[0.5, -0.5, -1], diffuse=[0.4, 0.4, 0.4],
                             castshadow=False)
    sc = spec.worldbody.add_camera(name="scene", pos=[2.2, -2.0, 1.7], fovy=55)
    sc.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODYCOM
    sc.targetbody = ROOT_BODY
    # base assist anchor: a mocap body the pelvis can be softly welded to (inactive by default)
    anchor = spec.worldbody.add_body(name=ASSIST_ANCHOR, mocap=True, pos=[0, 0, 0.76])
    anchor.add_site(name=f"{ASSIST_ANCHOR}_site", size=[0.01, 0.01, 0.01], group=5)
    eq = spec.add_equality(name=ASSIST_WELD, type=mujoco.mjtEq.mjEQ_WELD, name1=ROOT_BODY, name2=ASSIST_ANCHOR,
                           objtype=mujoco.mjtObj.mjOBJ_BODY)
    eq.active = False
    eq.solref = [0.04, 1.0]  # soft: an elastic band, not a rigid pin
    if scene is not None:
        scene.populate(spec)
    return spec


def compile_model(spec: mujoco.MjSpec, config: G1ModelConfig | None = None) -> G1Model:
    """Compile ``spec`` and gather indices."""
    cfg = config or G1ModelConfig()
    model = spec.compile()
    jq = np.array([model.jnt_qposadr[model.joint(j).id] for j in JOINT_NAMES])
    jd = np.array([model.jnt_dofadr[model.joint(j).id] for j in JOINT_NAMES])
    sites = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in THREE_POINT_SITES}
    home = model.qpos0.copy()
    robot_q = keyframe_qpos(cfg.keyframe)
    home[0:7] = robot_q[0:7]
    home[jq] = robot_q[7:]
    return G1Model(model=model, config=cfg, joint_qpos=jq, joint_dof=jd, site_ids=sites,
                   root_body=model.body(ROOT_BODY).id, motors=motor_specs(), home_qpos=home)


def build_model(config: G1ModelConfig | None = None, scene: Scene | None = None,
                edit: Callable[[mujoco.MjSpec], None] | None = None) -> G1Model:
    """Build and compile the G1 scene. ``edit`` may change the spec before compilation."""
    cfg = config or G1ModelConfig()
    spec = build_spec(cfg, scene)
    if edit is not None:
        edit(spec)
    return compile_model(spec, cfg)
