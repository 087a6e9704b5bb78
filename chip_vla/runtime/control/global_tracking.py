"""Global 3-point tracking: world-frame head 6D pose + wrist positions, the controller decides reach vs walk.

The paper's global policy tracks ``g = {p_head, r_head, p_lwrist, p_rwrist}`` in the **world** frame and sees
0.2 s of future targets to resolve the walk-vs-reach ambiguity. :class:`GlobalTrackingController` is that
mode on top of any :class:`~chip_vla.runtime.control.controller.LocalController` (it implements the same
Protocol, forwarding local-mode calls unchanged), each control step:

1. **Pose estimate**: the root pose from proprioception (ground truth in sim) plus an optional noise /
   drift model (:class:`PoseNoiseConfig`; the real robot fuses foot odometry, LiDAR-inertial odometry and
   the IMU). The noise only enters the world -> root conversion of the targets.
2. **World -> root**: ``p_r = R_est^T (p_w - p_est)``, ``R_r = R_est^T R_w`` (:func:`world_to_root`).
   Wrist orientations are free in this mode: the controller keeps the hold orientation of the last reset
   (root frame) unless the command gives one.
3. **Walk or reach**: the root pose the targets imply — the head target less the standing head offset,
   heading = the head target's yaw, moved toward any wrist target that is beyond a comfortable reach from
   its shoulder — gives the planner's base velocity and yaw rate (root frame): the change of that pose
   over the **preview** (``preview_s`` ahead) as feed-forward, plus a proportional correction with a dead
   band, so small target motions are reached, not walked; the head height gives the pelvis height command.

A NaN/inf in the world targets holds the last valid ones (as the local mode does); per-hand 1/k and hand
closure pass through to the local controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from chip_vla.rotations import quat_to_matrix, yaw_matrix
from chip_vla.runtime.control.controller import LocalController
from chip_vla.runtime.control.locomotion import wrap, yaw_of
from chip_vla.runtime.control.types import (
    BaseCommand,
    CommandError,
    ControlInput,
    MotorCommand,
    Proprio,
    ThreePoint,
)


@dataclass(frozen=True)
class PoseNoiseConfig:
    """The sim's root pose estimate = ground truth + drift (random walk) + white noise. All zero: exact."""

    pos_noise_m: float = 0.0  # white noise std of the position estimate, per axis (x, y) [m]
    yaw_noise_rad: float = 0.0  # white noise std of the yaw estimate [rad]
    pos_drift_m_per_sqrt_s: float = 0.0  # random-walk drift of the position estimate [m / sqrt(s)]
    yaw_drift_rad_per_sqrt_s: float = 0.0  # random-walk drift of the yaw estimate [rad / sqrt(s)]
    seed: int = 0

    def describe(self) -> dict[str, float]:
        return {"pos_noise_m": self.pos_noise_m, "yaw_noise_rad": self.yaw_noise_rad,
                "pos_drift_m_per_sqrt_s": self.pos_drift_m_per_sqrt_s,
                "yaw_drift_rad_per_sqrt_s": self.yaw_drift_rad_per_sqrt_s}


@dataclass(frozen=True)
class GlobalTrackingConfig:
    """Walk-vs-reach decision of the global mode."""

    preview_s: float = 0.2  # how far ahead the target trajectory is read [s] (the paper: 0.2 s)
    head_offset: tuple[float, float, float] = (-0.004, 0.0, 0.394)  # standing head site, root frame [m]
    shoulders: tuple[tuple[float, float, float], ...] = ((0.0, 0.10, 0.29), (0.0, -0.10, 0.29))  # root frame [m]
    comfort_reach: float = 0.46  # wrists further than this from their shoulder make the robot walk [m]
    pos_gain: float = 1.2  # root position error -> walking speed [1/s]
    yaw_gain: float = 1.5  # heading error -> yaw rate [1/s]
    deadband_m: float = 0.04  # root position errors below this are left to the arms and waist [m]
    deadband_rad: float = 0.06  # heading errors below this are left to the waist [rad]
    max_speed: float = 0.4  # [m/s]
    min_speed: float = 0.06  # walking speed floor (above the planner's move threshold) [m/s]
    min_yaw_rate: float = 0.1  # turning rate floor [rad/s]
    max_yaw_rate: float = 0.6  # [rad/s]
    noise: PoseNoiseConfig = field(default_factory=PoseNoiseConfig)
    # compare the targets' root with the planner's path shifted by the root's offset from it at reset (False: the
    # path itself, which sits 3.9 cm ahead of a standing root: at the 4 cm dead band a standing robot creeps back)
    path_root_offset: bool = False


@dataclass
class GlobalTargets:
    """World-frame 3-point targets: head 6D pose, wrist positions (orientations optional)."""

    head_pos: np.ndarray  # (3,) [m]
    head_rot: np.ndarray  # (3, 3)
    wrist_pos: np.ndarray  # (2, 3) left, right [m]
    wrist_rot: np.ndarray | None = None  # (2, 3, 3) world; None: the controller chooses

    def finite(self) -> bool:
        arrs = [self.head_pos, self.head_rot, self.wrist_pos] + ([self.wrist_rot] if self.wrist_rot is not None else [])
        return all(bool(np.all(np.isfinite(a))) for a in arrs)


@dataclass
class GlobalCommand:
    """One control step of the global mode: targets now, the preview (``preview_s`` ahead), 1/k and closure."""

    targets: GlobalTargets
    compliance: np.ndarray  # (2,) 1/k [m/N]
    hands: np.ndarray  # (2,) closure 0..1
    preview: GlobalTargets | None = None  # the target trajectory ``preview_s`` ahead (None: the current one)
    # (2, 3) world-frame compliant axis per hand (unidirectional compliance only; e.g. the planned contact normals):
    # re-expressed in the measured hand frame every step, so the hand's orientation error does not turn the stiff
    # directions into the squeeze. None: the local controller's hand-frame axis.
    squeeze_axis_w: np.ndarray | None = None
    walk: bool = True  # False: stand (no base velocity / turning; the arms and waist reach), e.g. while grasping


def world_to_root(p_w: np.ndarray, R_w: np.ndarray | None, base_pos: np.ndarray,
                  base_R: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """World-frame point(s) ``p_w`` (..., 3) and rotation(s) ``R_w`` (..., 3, 3) in the root frame."""
    p_r = (np.asarray(p_w, float) - base_pos) @ base_R
    R_r = None if R_w is None else np.einsum("ji,...jk->...ik", base_R, np.asarray(R_w, float))
    return p_r, R_r


class PoseEstimator:
    """Ground truth + the noise/drift model of :class:`PoseNoiseConfig` (seeded)."""

    def __init__(self, cfg: PoseNoiseConfig, dt: float):
        self.cfg, self.dt = cfg, dt
        self.rng = np.random.default_rng(cfg.seed)
        self.drift = np.zeros(3)  # x, y, yaw

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.cfg.seed)
        self.drift[:] = 0.0

    def estimate(self, pr: Proprio) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        R = quat_to_matrix(pr.base_quat)
        if not (c.pos_noise_m or c.yaw_noise_rad or c.pos_drift_m_per_sqrt_s or c.yaw_drift_rad_per_sqrt_s):
            return np.asarray(pr.base_pos, float).copy(), R
        sq = np.sqrt(self.dt)
        self.drift += self.rng.normal(0.0, 1.0, 3) * sq * np.array([c.pos_drift_m_per_sqrt_s] * 2
                                                                    + [c.yaw_drift_rad_per_sqrt_s])
        white = self.rng.normal(0.0, 1.0, 3) * np.array([c.pos_noise_m, c.pos_noise_m, c.yaw_noise_rad])
        err = self.drift + white
        p = np.asarray(pr.base_pos, float).copy()
        p[:2] += err[:2]
        return p, yaw_matrix(err[2]) @ R


class GlobalTrackingController:
    """World-frame 3-point tracking over a local controller (same Protocol; ``step_global`` is the global mode)."""

    def __init__(self, local: LocalController, config: GlobalTrackingConfig | None = None):
        self.local = local
        self.cfg = config or GlobalTrackingConfig()
        self.estimator = PoseEstimator(self.cfg.noise, local.control_dt)
        self._hold_wrist_rot_r = np.tile(np.eye(3), (2, 1, 1))
        self._last: GlobalCommand | None = None
        self.last_base = BaseCommand()
        self.last_estimate: tuple[np.ndarray, np.ndarray] | None = None
        self.warnings: list[str] = []
        self._walking = self._turning = False
        self._root_offset = np.zeros(2)  # root xy less the planner's path, path frame (set at reset)
        self._fk: mujoco.MjData | None = None  # kinematics of the hands for world-frame squeeze axes
        self._base_cfg = getattr(local, "cfg", None)  # the local controller's config before any axis override

    # ---------------------------------------------------------------- the Protocol (local mode passes through)
    @property
    def diag(self):
        return self.local.diag

    @property
    def control_dt(self) -> float:
        return self.local.control_dt

    def reset(self, proprio: Proprio) -> None:
        self.local.reset(proprio)
        self.estimator.reset()
        self._hold_wrist_rot_r = self.local.current_targets().rot[1:3].copy()
        self._last = None
        self._walking = self._turning = False
        self.last_base = BaseCommand(height=float(proprio.base_pos[2]) - 0.02)
        # the planner's path runs between the feet, the root stands off it (measured: 3.9 cm behind at the
        # knees_bent keyframe, right at the 4 cm dead band: uncorrected, every standing robot stepped backward
        # forever); the offset at reset, in the path frame, puts the path where the root is
        path_xy, path_yaw = self.local.path_pose()
        off = np.asarray(proprio.base_pos[:2], float) - path_xy
        self._root_offset = yaw_matrix(path_yaw)[:2, :2].T @ off if self.cfg.path_root_offset else np.zeros(2)

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        return self.local.step(cmd, proprio)

    def current_targets(self) -> ThreePoint:
        return self.local.current_targets()

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        return self.local.reach_spheres()

    def path_pose(self) -> tuple[np.ndarray, float]:
        return self.local.path_pose()

    def hold_command(self, proprio: Proprio) -> GlobalCommand:
        """The world targets of the current reference (after reset): holding still."""
        t = self.local.current_targets()
        p, R = np.asarray(proprio.base_pos, float), quat_to_matrix(proprio.base_quat)
        return GlobalCommand(GlobalTargets(p + R @ t.pos[0], R @ t.rot[0], p + t.pos[1:3] @ R.T), np.zeros(2),
                             np.zeros(2))

    # ---------------------------------------------------------------- the global mode
    def desired_root(self, t: GlobalTargets) -> tuple[np.ndarray, float]:
        """Root xy and yaw the targets imply (head less its standing offset, pulled toward far wrists)."""
        c = self.cfg
        yaw = yaw_of(t.head_rot)
        Rz = yaw_matrix(yaw)
        xy = (t.head_pos - Rz @ np.asarray(c.head_offset))[:2]
        shift = np.zeros(2)
        for k in range(2):
            sh = np.array([*xy, 0.0]) + Rz @ np.asarray(c.shoulders[k])
            v = t.wrist_pos[k][:2] - sh[:2]
            n = float(np.linalg.norm(v))
            if n > c.comfort_reach:
                shift += v / n * (n - c.comfort_reach) / 2
        return xy + shift, yaw

    def base_command(self, cmd: GlobalCommand, p_est: np.ndarray, R_est: np.ndarray,
                     proprio: Proprio) -> BaseCommand:
        """Planner command: the velocity the preview implies (feed-forward: the implied root pose ``preview_s``
        ahead less the current one, over ``preview_s``) plus a proportional correction of the current error.
        The error is taken from the planner's smooth root path (no gait sway: chasing the swaying pelvis fed the
        sway back), shifted by the pose estimate's error."""
        c = self.cfg
        xy_now, yaw_now = self.desired_root(cmd.targets)
        fut = cmd.preview if cmd.preview is not None and cmd.preview.finite() else cmd.targets
        xy_fut, yaw_fut = self.desired_root(fut)
        path_xy, path_yaw = self.local.path_pose()
        R_true = quat_to_matrix(proprio.base_quat)
        xy_path = path_xy + yaw_matrix(path_yaw)[:2, :2] @ self._root_offset + (p_est[:2] - np.asarray(proprio.base_pos[:2]))
        yaw_path = wrap(path_yaw + wrap(yaw_of(R_est) - yaw_of(R_true)))
        Rp = yaw_matrix(yaw_path).T
        err_r = (Rp @ np.array([*(xy_now - xy_path), 0.0]))[:2]
        ff_r = (Rp @ np.array([*(xy_fut - xy_now), 0.0]))[:2] / c.preview_s
        e_yaw = wrap(yaw_now - yaw_path)
        ff_yaw = wrap(yaw_fut - yaw_now) / c.preview_s
        dist = float(np.linalg.norm(err_r))
        h = float(cmd.targets.head_pos[2]) - c.head_offset[2]  # the planner clamps it to its height range
        if not cmd.walk:
            self._walking = self._turning = False
            return BaseCommand(height=h)
        # hysteresis: walk while the target moves or the error is beyond the dead band, stop inside half of it;
        # never slower than min_speed (the planner ignores commands below its move threshold: a creep never arrives)
        moving = float(np.linalg.norm(ff_r)) > 0.5 * c.min_speed
        self._walking = moving or dist > (0.5 if self._walking else 1.0) * c.deadband_m
        v = np.zeros(2)
        if self._walking:
            v = ff_r + c.pos_gain * err_r
            sp = float(np.linalg.norm(v))
            if sp > 1e-9:
                v *= min(max(sp, c.min_speed), c.max_speed) / sp
        wz = 0.0
        turning = abs(ff_yaw) > 0.5 * c.min_yaw_rate
        self._turning = turning or abs(e_yaw) > (0.5 if self._turning else 1.0) * c.deadband_rad
        if self._turning:
            w = ff_yaw + c.yaw_gain * e_yaw
            wz = float(np.sign(w)) * min(max(abs(w), c.min_yaw_rate), c.max_yaw_rate) if abs(w) > 1e-9 else 0.0
        return BaseCommand(vx=float(v[0]), vy=float(v[1]), yaw_rate=float(wz), height=h)

    def hand_frame_axes(self, axis_w: np.ndarray, R_est: np.ndarray, proprio: Proprio) -> np.ndarray:
        """(2, 3) world axes -> each hand's frame: through the pose estimate (world -> root) and the hands'
        forward kinematics from the measured joints (root -> hand)."""
        g1 = self.local.g1
        if self._fk is None:
            self._fk = mujoco.MjData(g1.model)
        d = self._fk
        d.qpos[0:3] = 0.0
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        d.qpos[g1.joint_qpos] = proprio.q
        mujoco.mj_kinematics(g1.model, d)
        out = np.zeros((2, 3))
        for k, name in enumerate(("left_wrist", "right_wrist")):
            R_hand_r = d.site_xmat[g1.site(name)].reshape(3, 3)
            a_r = R_est.T @ axis_w[k]
            out[k] = R_hand_r.T @ (a_r / np.linalg.norm(a_r))
        return out

    def _set_squeeze_axes(self, axis_w: np.ndarray, R_est: np.ndarray, proprio: Proprio) -> None:
        """The local controller's unidirectional axes for this step (its config replaced; it re-reads it)."""
        base = self._base_cfg
        if base is None or not base.impedance.unidirectional:
            raise CommandError("squeeze_axis_w needs a model-based local controller in unidirectional mode")
        ax = self.hand_frame_axes(axis_w, R_est, proprio)
        self.local.cfg = replace(base, impedance=replace(base.impedance, axis=tuple(ax.ravel().tolist())))

    def step_global(self, cmd: GlobalCommand, proprio: Proprio) -> MotorCommand:
        """One control step in the global mode."""
        self.warnings = []
        if not (cmd.targets.finite() and np.all(np.isfinite(cmd.compliance)) and np.all(np.isfinite(cmd.hands))):
            if self._last is None:
                raise CommandError("first global command contains NaN/inf; nothing valid to hold")
            self.warnings.append("non-finite global command rejected: holding the last valid world targets")
            cmd = self._last
        else:
            self._last = cmd
        p_est, R_est = self.estimator.estimate(proprio)
        self.last_estimate = (p_est, R_est)
        t = cmd.targets
        pos_r, rot_r = world_to_root(np.vstack([t.head_pos[None], t.wrist_pos]), t.head_rot, p_est, R_est)
        wrist_rot = self._hold_wrist_rot_r if t.wrist_rot is None else world_to_root(np.zeros(3), t.wrist_rot,
                                                                                     p_est, R_est)[1]
        targets = ThreePoint(pos_r, np.stack([rot_r, wrist_rot[0], wrist_rot[1]]))
        base = self.base_command(cmd, p_est, R_est, proprio)
        self.last_base = base
        if cmd.squeeze_axis_w is not None:
            self._set_squeeze_axes(np.asarray(cmd.squeeze_axis_w, float), R_est, proprio)
        return self.local.step(ControlInput(targets, np.asarray(cmd.compliance, float), np.asarray(cmd.hands, float),
                                            base), proprio)
