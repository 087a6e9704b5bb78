"""Kinematic lower-body planner: (vx, vy, yaw_rate, height) -> foot targets and a root reference.

Standing and squatting are physical: the planner places the desired pelvis so that the measured
centre of mass sits over the middle of the feet (a PI loop on the CoM error), and the legs'
reference IK keeps the feet flat where they stand. Translation and turning step the feet along
the planner's root path with a simple alternating gait; the **base assist** (applied by the sim,
see :mod:`chip_vla.runtime.sim.physics`) may pull the pelvis along that path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip_vla.rotations import yaw_matrix
from chip_vla.runtime.control.types import BaseCommand


def yaw_of(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def clampf(x: float, lo: float, hi: float) -> float:
    """Scalar clamp (np.clip costs ~10 us per call)."""
    return lo if x < lo else hi if x > hi else x


def clampv(x: np.ndarray, lo, hi) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class PlannerConfig:
    """Lower-body planner parameters."""

    min_height: float = 0.50  # lowest pelvis height command [m] (ankle dorsiflexion limit below)
    max_height: float = 0.79  # highest pelvis height command [m]
    max_speed: float = 0.6  # |vx|, |vy| limit [m/s]
    max_yaw_rate: float = 1.0  # [rad/s]
    height_rate: float = 0.25  # max change of the height reference [m/s]
    step_time: float = 0.4  # duration of one swing [s]
    step_height: float = 0.06  # swing foot clearance [m]
    stance_half_width: float = 0.118  # lateral offset of each foot from the root path [m]
    com_kp: float = 0.5  # capture-point error -> pelvis offset proportional gain [1]
    com_ki: float = 0.5  # integral gain [1/s]
    com_offset_limit: float = 0.08  # |pelvis offset| correction limit [m]
    pelvis_x_offset: float = 0.0  # desired CoM x relative to the feet centre [m]
    move_threshold: float = 0.02  # commands below this count as standing
    stand_height: float = 0.74  # nominal standing pelvis height [m]
    squat_pitch_gain: float = 1.6  # forward pelvis pitch per metre below stand_height [rad/m]
    foot_track_rate: float = 0.10  # standing: planned feet move toward the measured feet at most this fast [m/s]


@dataclass
class PlannerOutput:
    foot_pos_r: np.ndarray  # (2, 3) foot site targets in the desired root frame
    foot_rot_r: np.ndarray  # (2, 3, 3)
    root_pos_w: np.ndarray  # (3,) desired pelvis position
    root_yaw_w: float  # desired pelvis yaw
    root_pitch: float  # desired pelvis pitch (forward lean when squatting) [rad]
    stepping: bool


class LowerBodyPlanner:
    """Plans where the feet and the pelvis should be; keeps its state between control steps."""

    def __init__(self, config: PlannerConfig | None = None, foot_site_height: float = 0.0):
        self.cfg = config or PlannerConfig()
        self.foot_h = foot_site_height  # foot site height above the floor when flat [m]
        self.reset(np.zeros((2, 3)), 0.0, 0.74)

    def reset(self, feet_w: np.ndarray, yaw: float, height: float) -> None:
        self.feet_w = np.asarray(feet_w, float).copy()  # (2,3) planted foot positions
        self.feet_yaw = np.array([yaw, yaw], float)
        centre = self.feet_w.mean(0)
        self.path_xy = centre[:2].copy()
        self.path_yaw = yaw
        self.height = height
        self.com_int = np.zeros(2)
        self.swing = -1  # -1 none, 0 left, 1 right
        self.swing_t = 0.0
        self.swing_from = np.zeros(3)
        self.swing_from_yaw = 0.0
        self.next_swing = 0
        self.last_moving = False
        self._settled = False  # feet checked against their nominal spots since the last motion

    # the compiled path (planner_kernel.py) keeps this state in one vector while it runs
    def as_vector(self) -> np.ndarray:
        """The planner state as the float vector of :data:`chip_vla.runtime.control.planner_kernel.STATE`."""
        return np.concatenate([self.feet_w.ravel(), self.feet_yaw, self.path_xy,
                               [self.path_yaw, self.height], self.com_int,
                               [self.swing, self.swing_t], self.swing_from,
                               [self.swing_from_yaw, self.next_swing, float(self.last_moving), float(self._settled)]])

    def load_vector(self, S: np.ndarray) -> None:
        """Set the attributes from a state vector (the inverse of :meth:`as_vector`)."""
        self.feet_w = S[0:6].reshape(2, 3).copy()
        self.feet_yaw = S[6:8].copy()
        self.path_xy = S[8:10].copy()
        self.path_yaw, self.height = float(S[10]), float(S[11])
        self.com_int = S[12:14].copy()
        self.swing, self.swing_t = int(S[14]), float(S[15])
        self.swing_from = S[16:19].copy()
        self.swing_from_yaw, self.next_swing = float(S[19]), int(S[20])
        self.last_moving, self._settled = bool(S[21]), bool(S[22])

    def _nominal_foot(self, k: int, xy: np.ndarray, yaw: float) -> np.ndarray:
        side = 1.0 if k == 0 else -1.0
        off = yaw_matrix(yaw) @ np.array([0.0, side * self.cfg.stance_half_width, 0.0])
        return np.array([xy[0] + off[0], xy[1] + off[1], self.foot_h])

    def update(self, cmd: BaseCommand, com_w: np.ndarray, com_vel_w: np.ndarray, root_pos_w: np.ndarray,
               dt: float, feet_meas_w: np.ndarray | None = None) -> PlannerOutput:
        """One planner step. ``feet_meas_w`` (2, 3): the measured foot sites; while no foot swings the planned
        feet follow them (rate-limited), so the CoM target is the real support (a step that landed short,
        or a foot that slid, does not leave the body balanced over feet that are not there)."""
        c = self.cfg
        vx = clampf(float(cmd.vx), -c.max_speed, c.max_speed)
        vy = clampf(float(cmd.vy), -c.max_speed, c.max_speed)
        wz = clampf(float(cmd.yaw_rate), -c.max_yaw_rate, c.max_yaw_rate)
        h_cmd = clampf(float(cmd.height), c.min_height, c.max_height)
        self.height += clampf(h_cmd - self.height, -c.height_rate * dt, c.height_rate * dt)
        moving = abs(vx) > c.move_threshold or abs(vy) > c.move_threshold or abs(wz) > 2.5 * c.move_threshold

        # the root path integrates the commands
        if moving:
            self.path_xy = self.path_xy + yaw_matrix(self.path_yaw)[:2, :2] @ np.array([vx, vy]) * dt
            self.path_yaw = wrap(self.path_yaw + wz * dt)

        # gait: alternate swings while moving or while the feet are far from their nominal spots
        if moving:
            self._settled = False
        if self.swing < 0 and not self._settled:
            far = max(np.linalg.norm(self.feet_w[k, :2] - self._nominal_foot(k, self.path_xy, self.path_yaw)[:2])
                      for k in range(2))
            yaw_far = max(abs(wrap(self.feet_yaw[k] - self.path_yaw)) for k in range(2))
            self._settled = not (moving or far > 0.03 or yaw_far > 0.08)
            if not self._settled:
                self.swing = self.next_swing
                self.swing_t = 0.0
                self.swing_from = self.feet_w[self.swing].copy()
                self.swing_from_yaw = float(self.feet_yaw[self.swing])
        if self.swing >= 0:
            k = self.swing
            self.swing_t += dt
            s = min(self.swing_t / c.step_time, 1.0)
            # land where the foot belongs half a step ahead on the path
            ahead_xy = self.path_xy + yaw_matrix(self.path_yaw)[:2, :2] @ np.array([vx, vy]) * 0.5 * c.step_time
            ahead_yaw = wrap(self.path_yaw + wz * 0.5 * c.step_time)
            land = self._nominal_foot(k, ahead_xy, ahead_yaw)
            blend = 0.5 - 0.5 * np.cos(np.pi * s)
            p = (1 - blend) * self.swing_from + blend * land
            p[2] = self.foot_h + c.step_height * np.sin(np.pi * s)
            self.feet_w[k] = p
            self.feet_yaw[k] = wrap(self.swing_from_yaw + blend * wrap(ahead_yaw - self.swing_from_yaw))
            if s >= 1.0:
                self.feet_w[k, 2] = self.foot_h
                self.swing = -1
                self.next_swing = 1 - k
        self.last_moving = moving
        if feet_meas_w is not None and self.swing < 0 and not moving:
            lim = c.foot_track_rate * dt
            step = clampv(np.asarray(feet_meas_w, float)[:, :2] - self.feet_w[:, :2], -lim, lim)
            self.feet_w[:, :2] += step
            self.path_xy = self.path_xy + step.mean(0)  # the path stays between the feet

        # desired pelvis: CoM over the feet centre (PI on the measured CoM error)
        centre = self.feet_w[:, :2].mean(0)
        yaw = wrap(float(np.arctan2(np.sin(self.feet_yaw).sum(), np.cos(self.feet_yaw).sum())))
        fwd = yaw_matrix(yaw)[:2, :2]
        target_com = centre + fwd @ np.array([c.pelvis_x_offset, 0.0])
        if self.swing >= 0:  # over the stance foot while one foot is in the air
            target_com = self.feet_w[1 - self.swing, :2]
        omega0 = np.sqrt(9.81 / max(self.height, 0.3))
        capture = com_w[:2] + com_vel_w[:2] / omega0  # instantaneous capture point
        err = target_com - capture
        self.com_int = clampv(self.com_int + c.com_ki * err * dt, -c.com_offset_limit, c.com_offset_limit)
        com_minus_root = com_w[:2] - root_pos_w[:2]
        root_xy = target_com - com_minus_root + clampv(c.com_kp * err, -0.05, 0.05) + self.com_int
        root_w = np.array([root_xy[0], root_xy[1], self.height])

        pitch = clampf(c.squat_pitch_gain * (c.stand_height - self.height), 0.0, 0.6)
        cp, sp = np.cos(pitch), np.sin(pitch)
        R_root_w = yaw_matrix(yaw) @ np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        foot_pos_r = np.stack([R_root_w.T @ (self.feet_w[k] - root_w) for k in range(2)])
        foot_rot_r = np.stack([R_root_w.T @ yaw_matrix(self.feet_yaw[k]) for k in range(2)])
        return PlannerOutput(foot_pos_r, foot_rot_r, root_w, yaw, pitch, self.swing >= 0)
