"""A learned CHIP/SONIC-style whole-body controller from ONNX, behind the :class:`LocalController` interface.

Per control step (50 Hz by default, SONIC's policy rate) the controller builds the flat observation
of :data:`chip_vla.runtime.control.sonic_layout.SONIC_3POINT_TERMS` (docs/robot.md lists every offset):

* 3-point targets from the :class:`ControlInput` (already in the pelvis frame, at SONIC's body
  offsets: head = ``torso_link`` + (0, 0, 0.35), wrists = ``*_wrist_yaw_link`` + (0.18, -+0.025, 0)),
  reordered to SONIC's [left_wrist, right_wrist, head], orientations as quaternions (w, x, y, z);
* compliance ``1/k`` per hand, clamped to [0, 0.05] m/N and observed x 10 (CHIP's deploy scaling);
* the base command (vx, vy, yaw_rate, height) — chip_vla's stand-in for SONIC's planner lower-body
  reference;
* 10-frame histories (oldest first; filled with the reset state) of the pelvis angular velocity
  (body frame), joint positions relative to the default pose, joint velocities, the previous raw
  actions (IsaacLab order) and the gravity direction in the pelvis frame.

The network's output ``a`` (29, IsaacLab order) becomes joint targets in MuJoCo/Unitree order,
``q = default + scale * a[isaaclab_to_mujoco]`` with ``scale = 0.25 effort / kp``, sent with
SONIC's PD gains (``kp = armature w^2``, ``kd = 2 zeta armature w``, w = 2 pi 10 Hz, zeta = 2).

Bad input: an ONNX model whose input width is not the layout's is an :class:`OnnxLayoutError`
(with the layout table) at load; :func:`load_learned_controller` with ``on_error="damp"`` returns a
:class:`DampingController` carrying the message instead. A failure at run time (a dynamic input
that the graph cannot take, NaN outputs) latches :attr:`LearnedController.fault` and every later
step returns damping.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from chip_vla.layout import COMPLIANCE_MAX, COMPLIANCE_MIN, NUM_JOINTS
from chip_vla.rotations import matrix_to_quat, quat_to_matrix
from chip_vla.runtime.control.config import ReachEnvelope
from chip_vla.runtime.control.sonic_layout import (
    HISTORY,
    ISAACLAB_JOINT_NAMES,
    SONIC_DEFAULT_JOINT_POS,
    ObsLayout,
    order_maps,
    sonic_gains,
)
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio, ThreePoint
from chip_vla.runtime.errors import ChipRuntimeError

log = logging.getLogger(__name__)

SONIC_POINT_ORDER = (1, 2, 0)  # chip_vla rows (head, left_wrist, right_wrist) -> SONIC (left, right, head)
COMPLIANCE_OBS_SCALE = 10.0


class OnnxLayoutError(ChipRuntimeError, ValueError):
    """The ONNX controller does not take chip_vla's observation layout or give 29 actions."""


@dataclass(frozen=True)
class LearnedControllerConfig:
    """A learned whole-body controller (defaults: SONIC's G1 conventions)."""

    control_dt: float = 0.02  # policy period [s] (SONIC: 50 Hz)
    layout: ObsLayout = field(default_factory=ObsLayout)
    isaaclab_joint_names: tuple[str, ...] = ISAACLAB_JOINT_NAMES  # the policy's joint order
    default_joint_pos: tuple[float, ...] = SONIC_DEFAULT_JOINT_POS  # MuJoCo order [rad]
    action_scale: tuple[float, ...] | None = None  # MuJoCo order; None: 0.25 effort / kp of SONIC's motors
    kp: tuple[float, ...] | None = None  # MuJoCo order; None: SONIC's stiffness
    kd: tuple[float, ...] | None = None  # MuJoCo order; None: SONIC's damping
    action_clip: float | None = 20.0  # |raw action| bound before scaling (None: none)
    damping_kd: float = 2.0  # damping mode after a fault [N m s/rad]
    input_name: str | None = None  # ONNX input/output names (None: the model's first)
    output_name: str | None = None
    threads: int = 1  # onnxruntime intra-op threads

    def __post_init__(self) -> None:
        if not 0.001 <= self.control_dt <= 0.1:
            raise ValueError(f"LearnedControllerConfig.control_dt must be in [0.001, 0.1] s, got {self.control_dt}")
        for name in ("default_joint_pos", "action_scale", "kp", "kd"):
            v = getattr(self, name)
            if v is not None and len(v) != NUM_JOINTS:
                raise ValueError(f"LearnedControllerConfig.{name} must have {NUM_JOINTS} values, got {len(v)}")


@dataclass
class LearnedDiagnostics:
    """:class:`~chip_vla.runtime.control.controller.StepDiagnostics` of a learned controller's step."""

    obs: np.ndarray
    raw_action: np.ndarray  # (29,) IsaacLab order
    planner = None  # SimControlLoop reads diag.planner; a learned controller has no separate planner
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS, bool))  # |raw action| at the clip
    warnings: list[str] = field(default_factory=list)  # e.g. a clamped 1/k
    target_clipped: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))  # never: no reach envelope
    target_clipped: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))  # targets are not saturated


class _BaseFrameMixin:
    """The LocalController members of a controller without a separate planner or reach envelope."""

    cfg: LearnedControllerConfig
    _base_xy_yaw: tuple[np.ndarray, float] = (np.zeros(2), 0.0)

    @property
    def control_dt(self) -> float:
        return self.cfg.control_dt

    def path_pose(self) -> tuple[np.ndarray, float]:
        """No planner: the pelvis pose estimate of the last step (xy, yaw)."""
        return self._base_xy_yaw[0].copy(), self._base_xy_yaw[1]

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        """No reach envelope (the policy sees the raw targets): unbounded spheres at the nominal shoulders."""
        return np.array([[0.0, 0.17, 0.24], [0.0, -0.17, 0.24]]), float("inf")

    def _track_base(self, proprio: Proprio) -> None:
        R = quat_to_matrix(np.asarray(proprio.base_quat, float))
        self._base_xy_yaw = (np.asarray(proprio.base_pos, float)[:2].copy(), float(np.arctan2(R[1, 0], R[0, 0])))


def gravity_in_pelvis(quat_wxyz: np.ndarray) -> np.ndarray:
    """World gravity direction (0, 0, -1) expressed in the pelvis frame."""
    return quat_to_matrix(np.asarray(quat_wxyz, float)).T @ np.array([0.0, 0.0, -1.0])


def three_point_obs(targets: ThreePoint) -> tuple[np.ndarray, np.ndarray]:
    """(9,) positions and (12,) quaternions (w >= 0) in SONIC's [left_wrist, right_wrist, head] order."""
    order = list(SONIC_POINT_ORDER)
    quats = matrix_to_quat(targets.rot[order])
    quats = quats * np.where(quats[:, :1] < 0, -1.0, 1.0)
    return targets.pos[order].reshape(9), quats.reshape(12)


class DampingController(_BaseFrameMixin):
    """A LocalController that only damps (the safe stand-in when a learned controller cannot run)."""

    def __init__(self, reason: str, damping_kd: float = 2.0, control_dt: float = 0.02) -> None:
        self.fault = reason
        self.damping_kd = damping_kd
        self.cfg = LearnedControllerConfig(control_dt=control_dt, damping_kd=damping_kd)
        self.diag = None

    def reset(self, proprio: Proprio) -> None:
        pass

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        self._track_base(proprio)
        return MotorCommand.damping(proprio.q, self.damping_kd)

    def current_targets(self) -> ThreePoint:
        raise ChipRuntimeError(f"the damping stand-in holds no targets ({self.fault})")


class LearnedController(_BaseFrameMixin):
    """SONIC-convention ONNX policy -> joint PD targets."""

    def __init__(self, onnx_path: str | Path, config: LearnedControllerConfig | None = None, g1=None) -> None:
        import onnxruntime as ort

        self.cfg = config or LearnedControllerConfig()
        self.path = Path(onnx_path)
        self.g1 = g1
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.cfg.threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise OnnxLayoutError(f"cannot load ONNX controller {self.path}: {e}") from None
        self._check_io()
        self.i2m, self.m2i = order_maps(self.cfg.isaaclab_joint_names)
        gains = sonic_gains()
        self.default = np.array(self.cfg.default_joint_pos, float)
        self.scale = np.array(self.cfg.action_scale, float) if self.cfg.action_scale else gains.action_scale
        self.kp = np.array(self.cfg.kp, float) if self.cfg.kp else gains.kp
        self.kd = np.array(self.cfg.kd, float) if self.cfg.kd else gains.kd
        self.slices = self.cfg.layout.offsets()
        self._obs = np.zeros((1, self.cfg.layout.size), np.float32)
        self._hist: dict[str, deque] = {}
        self._last_action = np.zeros(NUM_JOINTS)
        self.fault: str | None = None
        self.diag: LearnedDiagnostics | None = None
        self._warnings: list[str] = []
        self._base_pose = (np.zeros(2), 0.0)

    @property
    def control_dt(self) -> float:
        """Policy period [s]."""
        return self.cfg.control_dt

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        """(2, 3) root-frame shoulder positions of the default pose and the model-based reach radius [m]
        (the learned policy saturates nothing itself; experts use this to keep targets reachable)."""
        d = self._default_pose_data()
        Rr, pr = d.xmat[self.g1.root_body].reshape(3, 3), d.xpos[self.g1.root_body]
        centres = np.stack([Rr.T @ (d.xpos[self.g1.body(f"{s}_shoulder_pitch_link")] - pr) for s in ("left", "right")])
        return centres, float(ReachEnvelope().max_reach)

    def path_pose(self) -> tuple[np.ndarray, float]:
        """The pelvis' world (xy, yaw) at the last step: a learned controller has no separate planner path."""
        return self._base_pose[0].copy(), self._base_pose[1]

    def _default_pose_data(self):
        if self.g1 is None:
            raise ValueError("LearnedController needs the G1 model for the 3-point poses of its default pose: "
                             "pass g1=build_model()")
        import mujoco

        d = mujoco.MjData(self.g1.model)
        d.qpos[:] = self.g1.home_qpos
        d.qpos[self.g1.joint_qpos] = self.default
        mujoco.mj_kinematics(self.g1.model, d)
        return d

    def _check_io(self) -> None:
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        names_in, names_out = [i.name for i in ins], [o.name for o in outs]
        if self.cfg.input_name is not None and self.cfg.input_name not in names_in:
            raise OnnxLayoutError(f"{self.path}: no input {self.cfg.input_name!r}; inputs are: {', '.join(names_in)}")
        if self.cfg.output_name is not None and self.cfg.output_name not in names_out:
            raise OnnxLayoutError(f"{self.path}: no output {self.cfg.output_name!r}; outputs are: {', '.join(names_out)}")
        if len(ins) != 1 and self.cfg.input_name is None:
            raise OnnxLayoutError(f"{self.path}: expected one input (the flat observation), got {names_in}")
        inp = next(i for i in ins if i.name == (self.cfg.input_name or ins[0].name))
        out = next(o for o in outs if o.name == (self.cfg.output_name or outs[0].name))
        self.input_name, self.output_name = inp.name, out.name
        want = self.cfg.layout.size
        width = inp.shape[-1] if inp.shape else None
        if len(inp.shape) != 2 or (isinstance(width, int) and width != want):
            raise OnnxLayoutError(
                f"{self.path}: input {inp.name!r} has shape {inp.shape}; chip_vla's SONIC 3-point layout needs "
                f"(batch, {want}):\n{self.cfg.layout.describe()}")
        owidth = out.shape[-1] if out.shape else None
        if isinstance(owidth, int) and owidth != NUM_JOINTS:
            raise OnnxLayoutError(f"{self.path}: output {out.name!r} has shape {out.shape}; expected (batch, 29) joint "
                                  "actions in IsaacLab order")

    # ------------------------------------------------------------------ LocalController
    def reset(self, proprio: Proprio) -> None:
        self._last_action[:] = 0.0
        self.fault = None
        frames = self._frames(proprio)
        self._hist = {k: deque([v.copy() for _ in range(HISTORY)], maxlen=HISTORY) for k, v in frames.items()}
        self._hist["his_last_actions_10frame_step1"] = deque([np.zeros(NUM_JOINTS) for _ in range(HISTORY)],
                                                             maxlen=HISTORY)

    def _frames(self, pr: Proprio) -> dict[str, np.ndarray]:
        q_rel = np.asarray(pr.q, float) - self.default
        return {"his_base_angular_velocity_10frame_step1": np.asarray(pr.base_angvel, float),
                "his_body_joint_positions_10frame_step1": q_rel[self.m2i],
                "his_body_joint_velocities_10frame_step1": np.asarray(pr.dq, float)[self.m2i],
                "his_gravity_dir_10frame_step1": gravity_in_pelvis(pr.base_quat)}

    def observation(self, cmd: ControlInput, proprio: Proprio) -> np.ndarray:
        """Push this step's frame into the histories and return the flat observation (1, D)."""
        if not self._hist:
            self.reset(proprio)
        for k, v in self._frames(proprio).items():
            self._hist[k].append(v)
        self._hist["his_last_actions_10frame_step1"].append(self._last_action.copy())
        pos, quat = three_point_obs(cmd.targets)
        raw = np.asarray(cmd.compliance, float)
        comp = np.minimum(np.maximum(raw, COMPLIANCE_MIN), COMPLIANCE_MAX)
        self._warnings = []
        if np.any(np.abs(comp - raw) > 1e-6):
            self._warnings.append(f"compliance {np.round(raw, 4).tolist()} clamped to [{COMPLIANCE_MIN}, "
                                  f"{COMPLIANCE_MAX}] m/N")
            log.warning(self._warnings[-1])
        q_b = np.asarray(proprio.base_quat, float)
        yaw = float(np.arctan2(2 * (q_b[0] * q_b[3] + q_b[1] * q_b[2]), 1 - 2 * (q_b[2] ** 2 + q_b[3] ** 2)))
        self._base_pose = (np.asarray(proprio.base_pos, float)[:2].copy(), yaw)
        b = cmd.base
        values = {"vr_3point_local_target": pos, "vr_3point_local_orn_target": quat,
                  "compliance": COMPLIANCE_OBS_SCALE * comp,
                  "base_command": np.array([b.vx, b.vy, b.yaw_rate, b.height])}
        obs = self._obs
        for t in self.cfg.layout.terms:
            s = self.slices[t.name]
            obs[0, s] = np.concatenate(list(self._hist[t.name])) if t.name in self._hist else values[t.name]
        return obs

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        self._track_base(proprio)
        if self.fault is not None:
            return MotorCommand.damping(proprio.q, self.cfg.damping_kd)
        try:
            obs = self.observation(cmd, proprio)
            a = np.asarray(self.session.run([self.output_name], {self.input_name: obs})[0], float).reshape(-1)
            if a.shape != (NUM_JOINTS,):
                raise OnnxLayoutError(f"controller output has {a.size} values, expected {NUM_JOINTS}")
            if not np.all(np.isfinite(a)):
                raise OnnxLayoutError("controller output contains NaN/inf")
        except Exception as e:  # any failure of the policy: latch and damp
            self.fault = (f"learned controller {self.path.name} failed ({type(e).__name__}: {e}); "
                          f"observation layout is {self.cfg.layout.size} floats; motors held in damping")
            log.error(self.fault)
            return MotorCommand.damping(proprio.q, self.cfg.damping_kd)
        saturated = np.zeros(NUM_JOINTS, bool)
        if self.cfg.action_clip is not None:
            saturated = (np.abs(a) >= self.cfg.action_clip)[self.i2m]
            a = np.clip(a, -self.cfg.action_clip, self.cfg.action_clip)
        self._last_action = a
        q_target = self.default + self.scale * a[self.i2m]  # IsaacLab -> MuJoCo order
        self.diag = LearnedDiagnostics(obs=obs.copy(), raw_action=a.copy(), saturated=saturated,
                                       warnings=list(self._warnings))
        return MotorCommand(q=q_target, dq=np.zeros(NUM_JOINTS), kp=self.kp.copy(), kd=self.kd.copy(),
                            tau=np.zeros(NUM_JOINTS))

    def current_targets(self) -> ThreePoint:
        """The 3-point poses of the default pose (root frame); needs the G1 model (``g1=``)."""
        from chip_vla.layout import POINTS

        d = self._default_pose_data()
        Rr, pr = d.xmat[self.g1.root_body].reshape(3, 3), d.xpos[self.g1.root_body]
        pos = np.stack([Rr.T @ (d.site_xpos[self.g1.site(n)] - pr) for n in POINTS])
        rot = np.stack([Rr.T @ d.site_xmat[self.g1.site(n)].reshape(3, 3) for n in POINTS])
        return ThreePoint(pos, rot)


def load_learned_controller(onnx_path: str | Path, config: LearnedControllerConfig | None = None, g1=None,
                            on_error: str = "raise") -> LearnedController | DampingController:
    """Load the ONNX controller; ``on_error="damp"`` returns a :class:`DampingController` with the reason instead."""
    if on_error not in ("raise", "damp"):
        raise ValueError(f"on_error must be 'raise' or 'damp', got {on_error!r}")
    try:
        return LearnedController(onnx_path, config, g1)
    except OnnxLayoutError as e:
        if on_error == "raise":
            raise
        log.error("%s; motors held in damping", e)
        cfg = config or LearnedControllerConfig()
        return DampingController(str(e), cfg.damping_kd, cfg.control_dt)
