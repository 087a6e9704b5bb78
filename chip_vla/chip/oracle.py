"""The analytic Hooke oracle: what a perfect compliant controller does through SONIC's PD.

Given the commanded 3-point goal ``g`` (root frame), the per-hand compliance ``c = 1/k`` [m/N] and the
**true** wrist forces ``f`` (world frame, privileged), the oracle

1. solves an inverse kinematics of the 17 waist/arm joints to the Hooke target ``g + c R^T f`` (wrist
   positions shifted, orientations and the head unchanged), warm-started from its last solution
   (:func:`solve_ik`: damped least squares, joint limits, step-bounded);
2. adds the feed-forward that makes that pose the PD's equilibrium:
   ``q* = q_d + (bias(q) - J(q)^T f + kd dq_d) / kp`` (:func:`pd_target`), with ``bias`` MuJoCo's
   gravity + Coriolis force, ``J`` the wrist 3-point sites' position Jacobians and ``kd dq_d`` the
   damping lead of a moving goal;
3. sends ``q*`` with SONIC's kp/kd and no torque term — the same channel a learned policy has, with
   the same action clip — so it is the ceiling a policy of this action space can reach.

Two users: :class:`HookeOracle` (the bench's ceiling, a controller reading the sim's force) and
:func:`teacher_actions` (the distillation teacher inside :class:`~chip_vla.chip.env.ChipEnv`, where the
hindsight goal plus ``c R^T f`` is the reference itself, so ``q_d`` is the reference's joints and no IK
is needed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.chip.upper_body import UPPER, UpperBody
from chip_vla.layout import COMPLIANCE_MAX, COMPLIANCE_MIN, NUM_JOINTS
from chip_vla.runtime.control.kinematics import rot_error_w
from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio

ACTION_CLIP = 20.0  # = LearnedControllerConfig.action_clip


@dataclass(frozen=True)
class OracleConfig:
    """IK and feed-forward of the Hooke oracle."""

    ik_iters: int = 8  # damped-least-squares iterations per control step (warm-started)
    ik_damping: float = 1e-4  # DLS damping lambda^2 [m^2]
    rot_weight: float = 0.3  # weight of orientation errors [m/rad] against position errors
    max_step: float = 0.1  # joint change per IK iteration bound [rad]
    damping_lead: bool = True  # add kd dq_d / kp (a moving goal's PD lag)


def wrist_jacobians(ub: UpperBody, d: mujoco.MjData) -> np.ndarray:
    """Position Jacobians (2, 3, 17) of the left/right wrist 3-point sites over the 17 joints (world)."""
    out = np.empty((2, 3, 17))
    jacp = np.empty((3, ub.model.nv))
    for h in range(2):
        mujoco.mj_jacSite(ub.model, d, jacp, None, int(ub.site_ids[1 + h]))
        out[h] = jacp[:, ub.dof_adr]
    return out


def pd_target(ub: UpperBody, d: mujoco.MjData, q_goal: np.ndarray, dq_goal: np.ndarray, f_world: np.ndarray,
              damping_lead: bool = True) -> np.ndarray:
    """Joint targets (17,) whose PD equilibrium under the wrist forces ``f_world`` (2, 3) [N] is ``q_goal``.

    ``d`` must hold the current state with positions/velocities derived (``mj_forward`` or after a step).
    """
    J = wrist_jacobians(ub, d)  # (2, 3, 17)
    tau_ext = np.einsum("hij,hi->j", J, f_world)  # J^T f
    tau = d.qfrc_bias[ub.dof_adr] - tau_ext
    if damping_lead:
        tau = tau + ub.kd * dq_goal
    return q_goal + tau / ub.kp


def target_to_action(ub: UpperBody, q_star: np.ndarray) -> np.ndarray:
    """Raw actions (..., 17) of joint targets: ``(q* - default) / scale``, clipped like the learned controller."""
    return np.clip((q_star - ub.default_q) / ub.action_scale, -ACTION_CLIP, ACTION_CLIP)


def solve_ik(ub: UpperBody, d: mujoco.MjData, q_init: np.ndarray, pos_root: np.ndarray, rot_root: np.ndarray,
             cfg: OracleConfig) -> np.ndarray:
    """Joints (17,) placing the 3 points (POINTS order, root frame: pos (3, 3), rot (3, 3, 3)) by DLS.

    ``d`` is a scratch ``MjData`` (its ``qpos`` is overwritten).
    """
    m = ub.model
    q = np.clip(np.asarray(q_init, float).copy(), ub.q_lower, ub.q_upper)
    jacp, jacr = np.empty((3, m.nv)), np.empty((3, m.nv))
    J = np.empty((18, 17))
    e = np.empty(18)
    for _ in range(cfg.ik_iters):
        d.qpos[ub.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        R0, p0 = d.xmat[ub.root_body].reshape(3, 3), d.xpos[ub.root_body]
        for i, sid in enumerate(ub.site_ids):
            mujoco.mj_jacSite(m, d, jacp, jacr, int(sid))
            J[6 * i:6 * i + 3] = jacp[:, ub.dof_adr]
            J[6 * i + 3:6 * i + 6] = cfg.rot_weight * jacr[:, ub.dof_adr]
            e[6 * i:6 * i + 3] = p0 + R0 @ pos_root[i] - d.site_xpos[sid]
            e[6 * i + 3:6 * i + 6] = cfg.rot_weight * rot_error_w(R0 @ rot_root[i], d.site_xmat[sid])
        dq = J.T @ np.linalg.solve(J @ J.T + cfg.ik_damping * np.eye(18), e)
        dq *= min(1.0, cfg.max_step / max(np.abs(dq).max(), 1e-12))
        q = np.clip(q + dq, ub.q_lower, ub.q_upper)
    return q


def teacher_actions(ub: UpperBody, datas: list[mujoco.MjData], q_goal: np.ndarray, dq_goal: np.ndarray,
                    f_world: np.ndarray, damping_lead: bool = True) -> np.ndarray:
    """The oracle's raw actions (E, 17) for envs in the states ``datas`` (derived by ``mj_forward`` here)."""
    out = np.empty((len(datas), 17))
    for i, d in enumerate(datas):
        mujoco.mj_forward(ub.model, d)
        out[i] = target_to_action(ub, pd_target(ub, d, q_goal[i], dq_goal[i], f_world[i], damping_lead))
    return out


def teacher_actions_ik(ub: UpperBody, datas: list[mujoco.MjData], scratch: mujoco.MjData, pos_goal: np.ndarray,
                       rot_goal: np.ndarray, dq_goal: np.ndarray, f_world: np.ndarray, cfg: OracleConfig
                       ) -> np.ndarray:
    """Like :func:`teacher_actions`, with ``q_d`` from IK to the 3-point goal (E, 3, 3) / (E, 3, 3, 3) started at
    each env's **current** joints: the label resolves the arms' redundancy (elbow swivel) from the state the
    student sees, not from the reference's joints, which the 3-point goal does not determine."""
    out = np.empty((len(datas), 17))
    for i, d in enumerate(datas):
        mujoco.mj_forward(ub.model, d)
        q_d = solve_ik(ub, scratch, d.qpos[ub.qpos_adr], pos_goal[i], rot_goal[i], cfg)
        out[i] = target_to_action(ub, pd_target(ub, d, q_d, dq_goal[i], f_world[i], cfg.damping_lead))
    return out


class HookeOracle:
    """The ceiling controller of the bench: IK to ``g + c R^T f`` with the **true** force, through SONIC's PD.

    ``force_world`` returns the wrist forces (2, 3) [N, world] acting during the coming step (privileged:
    a learned policy must estimate them from its joint history). Only for the fixed-base upper body.
    """

    def __init__(self, ub: UpperBody, force_world: Callable[[], np.ndarray], control_dt: float = 0.02,
                 cfg: OracleConfig | None = None) -> None:
        self.ub, self.force_world, self.cfg = ub, force_world, cfg or OracleConfig()
        self._dt = control_dt
        self._scratch = mujoco.MjData(ub.model)
        self._state = mujoco.MjData(ub.model)
        self._q_ik: np.ndarray | None = None
        self._q_prev: np.ndarray | None = None
        self.default = np.array(SONIC_DEFAULT_JOINT_POS)
        self.fault: str | None = None
        self.diag = None

    @property
    def control_dt(self) -> float:
        return self._dt

    def reset(self, proprio: Proprio) -> None:
        self._q_ik = np.asarray(proprio.q, float)[UPPER].copy()
        self._q_prev = None

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        ub = self.ub
        if self._q_ik is None:
            self.reset(proprio)
        c = np.clip(np.asarray(cmd.compliance, float), COMPLIANCE_MIN, COMPLIANCE_MAX)
        f = np.asarray(self.force_world(), float)  # (2, 3)
        s = self._state
        s.qpos[ub.qpos_adr] = np.asarray(proprio.q, float)[UPPER]
        s.qvel[ub.dof_adr] = np.asarray(proprio.dq, float)[UPPER]
        mujoco.mj_forward(ub.model, s)
        R0 = s.xmat[ub.root_body].reshape(3, 3)
        pos = np.asarray(cmd.targets.pos, float).copy()
        pos[1:] += c[:, None] * (f @ R0)  # + c R^T f (rows: R^T f_h)
        q_d = solve_ik(ub, self._scratch, self._q_ik, pos, np.asarray(cmd.targets.rot, float), self.cfg)
        dq_d = np.zeros(17) if self._q_prev is None else (q_d - self._q_prev) / self._dt
        self._q_ik, self._q_prev = q_d, q_d
        a = target_to_action(ub, pd_target(ub, s, q_d, dq_d, f, self.cfg.damping_lead))
        q = self.default.copy()
        q[UPPER] = ub.default_q + ub.action_scale * a
        kp, kd = np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS)
        kp[UPPER], kd[UPPER] = ub.kp, ub.kd
        return MotorCommand(q=q, dq=np.zeros(NUM_JOINTS), kp=kp, kd=kd, tau=np.zeros(NUM_JOINTS))
