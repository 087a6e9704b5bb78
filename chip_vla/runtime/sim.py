"""MuJoCo backend of the G1: applies motor commands, steps physics, exposes proprioception.

The sim is also where the **base assist** lives (a named sim shortcut, off unless asked for): an
"elastic band" spring-damper wrench on the pelvis toward the planner's root path, like common G1
sims. Modes: ``off``; ``walk`` (only while the planner translates/turns — never while standing or
squatting); ``hold`` (always, e.g. to pin the pelvis in a force test). Every output that depends
on it reports :attr:`G1Sim.assists`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from chip_vla.layout import POINTS
from chip_vla.rotations import matrix_to_rot6d, yaw_matrix
from chip_vla.runtime.g1 import G1Model
from chip_vla.runtime.types import MotorCommand, Proprio

AssistMode = Literal["off", "walk", "hold"]


class SimulationError(RuntimeError):
    """The physics diverged (NaN/inf in the state) or the sim was misused."""


@dataclass(frozen=True)
class BaseAssistConfig:
    """The base assist (elastic band on the pelvis)."""

    mode: AssistMode = "off"
    k_pos: float = 3000.0  # [N/m] horizontal
    d_pos: float = 400.0  # [N s/m]
    k_z: float = 0.0  # [N/m] vertical (0: the legs carry the weight)
    k_rot: float = 600.0  # [N m/rad] roll/pitch/yaw
    d_rot: float = 60.0  # [N m s/rad]

    def __post_init__(self) -> None:
        if self.mode not in ("off", "walk", "hold"):
            raise ValueError(f"BaseAssistConfig.mode must be 'off', 'walk' or 'hold', got {self.mode!r}")


class G1Sim:
    """One simulated G1 in a scene."""

    def __init__(self, g1: G1Model, assist: BaseAssistConfig | None = None):
        self.g1 = g1
        self.m = g1.model
        self.d = mujoco.MjData(self.m)
        self.assist_cfg = assist or BaseAssistConfig()
        self._act_ids = np.arange(self.m.nu)
        self.external_force = np.zeros((2, 3))  # world-frame force at each wrist site [N]
        self.assist_active = False
        self._assist_target: tuple[np.ndarray, float] | None = None
        self._wrist_bodies = [g1.body(f"{s}_wrist_yaw_link") for s in ("left", "right")]
        self._wrist_sites = [g1.site(n) for n in ("left_wrist", "right_wrist")]
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        return float(self.d.time)

    @property
    def assists(self) -> dict[str, str | bool]:
        """Which sim shortcuts are configured / were active in the last step (reported in outputs)."""
        return {"base_assist": self.assist_cfg.mode, "base_assist_active": self.assist_active}

    def reset(self, qpos: np.ndarray | None = None) -> Proprio:
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:] = self.g1.home_qpos if qpos is None else qpos
        self.external_force[:] = 0
        self.assist_active = False
        self._assist_target = None
        mujoco.mj_forward(self.m, self.d)
        return self.proprio()

    def proprio(self) -> Proprio:
        d = self.d
        R = d.xmat[self.g1.root_body].reshape(3, 3)
        return Proprio(q=d.qpos[self.g1.joint_qpos].copy(), dq=d.qvel[self.g1.joint_dof].copy(),
                       base_pos=d.qpos[0:3].copy(), base_quat=d.qpos[3:7].copy(),
                       base_linvel=d.qvel[0:3].copy(), base_angvel=d.qvel[3:6].copy(), time=float(d.time))

    def three_point_r(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured 3-point poses in the root frame: pos (3, 3), rot (3, 3, 3)."""
        d = self.d
        Rr = d.xmat[self.g1.root_body].reshape(3, 3)
        pr = d.xpos[self.g1.root_body]
        pos = np.stack([Rr.T @ (d.site_xpos[self.g1.site(n)] - pr) for n in POINTS])
        rot = np.stack([Rr.T @ d.site_xmat[self.g1.site(n)].reshape(3, 3) for n in POINTS])
        return pos, rot

    def three_point_vector(self) -> np.ndarray:
        pos, rot = self.three_point_r()
        return np.concatenate([np.concatenate([pos[i], matrix_to_rot6d(rot[i])]) for i in range(3)])

    def pelvis_height(self) -> float:
        return float(self.d.xpos[self.g1.root_body][2])

    # ------------------------------------------------------------------ commands
    def apply(self, cmd: MotorCommand) -> None:
        """Set the 29 motor channels: tau = kp (q - q_m) + kd (dq - dq_m) + tau_ff, clipped by the motors."""
        m = self.m
        m.actuator_biasprm[:, 1] = -cmd.kp
        m.actuator_biasprm[:, 2] = -cmd.kd
        self.d.ctrl[:] = cmd.kp * cmd.q + cmd.kd * cmd.dq + cmd.tau

    def set_assist_target(self, root_pos_w: np.ndarray, root_yaw: float, active: bool) -> None:
        """Where the base assist pulls the pelvis (from the planner); ``active`` for mode 'walk'."""
        self._assist_target = (np.asarray(root_pos_w, float).copy(), float(root_yaw))
        mode = self.assist_cfg.mode
        self.assist_active = mode == "hold" or (mode == "walk" and active)

    def _apply_wrenches(self) -> None:
        d = self.d
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        for k in range(2):
            f = self.external_force[k]
            if np.any(f):
                mujoco.mj_applyFT(self.m, d, f, np.zeros(3), d.site_xpos[self._wrist_sites[k]],
                                  self._wrist_bodies[k], d.qfrc_applied)
        if self.assist_active and self._assist_target is not None:
            a = self.assist_cfg
            p_t, yaw_t = self._assist_target
            b = self.g1.root_body
            p = d.xpos[b]
            v = d.qvel[0:3]
            f = np.zeros(3)
            f[:2] = a.k_pos * (p_t[:2] - p[:2]) - a.d_pos * v[:2]
            if a.k_z > 0:
                f[2] = a.k_z * (p_t[2] - p[2]) - a.d_pos * v[2]
            R = d.xmat[b].reshape(3, 3)
            R_t = yaw_matrix(yaw_t)
            E = R_t @ R.T  # rotation from current to target, world
            e = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
            w_world = R @ d.qvel[3:6]
            torque = a.k_rot * e - a.d_rot * w_world
            mujoco.mj_applyFT(self.m, d, f, torque, p, b, d.qfrc_applied)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the current motor command; raise on divergence."""
        self._apply_wrenches()
        mujoco.mj_step(self.m, self.d, nstep=n)
        if not (np.all(np.isfinite(self.d.qpos)) and np.all(np.isfinite(self.d.qvel))):
            bad = int(np.flatnonzero(~np.isfinite(self.d.qvel))[0]) if not np.all(np.isfinite(self.d.qvel)) else -1
            raise SimulationError(f"simulation diverged at t={self.d.time:.3f} s (NaN/inf in the state, "
                                  f"first bad dof {bad}); lower the gains or the timestep")

    def contact_force_on_body(self, body_ids: set[int]) -> float:
        """Sum of normal contact forces [N] on geoms of the given bodies."""
        total = 0.0
        f6 = np.zeros(6)
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            b1 = self.m.geom_bodyid[c.geom1]
            b2 = self.m.geom_bodyid[c.geom2]
            if b1 in body_ids or b2 in body_ids:
                mujoco.mj_contactForce(self.m, self.d, i, f6)
                total += abs(f6[0])
        return total
