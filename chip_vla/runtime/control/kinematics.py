"""Robot-side kinematics for the controllers: joint groups, frames, and a reference IK.

Two MuJoCo datas on the robot-only model are used by the controller:

* ``state`` — set from proprioception (floating base included); gives the actual site poses,
  Jacobians (world frame), bias forces and mass-matrix products;
* ``ref`` — the kinematic reference, with the pelvis fixed at the origin (so positions are in
  the **root frame**); :class:`ReferenceIK` integrates it toward the 3-point and foot targets.

Names say the frame: ``*_w`` world, ``*_r`` root (pelvis) frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.g1 import G1Model

LEGS = np.arange(0, 12)
LEFT_LEG = np.arange(0, 6)
RIGHT_LEG = np.arange(6, 12)
WAIST = np.arange(12, 15)
LEFT_ARM = np.arange(15, 22)
RIGHT_ARM = np.arange(22, 29)
ARMS = (LEFT_ARM, RIGHT_ARM)
FOOT_SITES = ("left_foot", "right_foot")
WRISTS = ("left_wrist", "right_wrist")


def quat_of(mat9: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    m = mat9 if (mat9.ndim == 1 and mat9.flags.c_contiguous) else np.ascontiguousarray(mat9, dtype=np.float64).reshape(9)
    mujoco.mju_mat2Quat(q, m)
    return q


def rot_error_w(R_des: np.ndarray, R_cur: np.ndarray) -> np.ndarray:
    """World-frame rotation vector e with exp([e]) R_cur = R_des [rad]."""
    qd, qc = quat_of(R_des), quat_of(R_cur)
    e_local = np.empty(3)
    mujoco.mju_subQuat(e_local, qd, qc)  # qc * quat(e_local) = qd, e_local in the current frame
    return R_cur.reshape(3, 3) @ e_local  # works for a (9,) row of site_xmat or a (3, 3) matrix


@dataclass(frozen=True)
class JointLimits:
    lower: np.ndarray  # (29,)
    upper: np.ndarray  # (29,)

    @classmethod
    def of(cls, g1: G1Model, margin: float = 0.02) -> JointLimits:
        m = g1.model
        r = np.array([m.jnt_range[m.joint(j).id] for j in JOINT_NAMES])
        return cls(r[:, 0] + margin, r[:, 1] - margin)

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(q, self.lower), self.upper)


class RobotState:
    """The controller's view of the robot, computed from proprioception."""

    def __init__(self, g1: G1Model):
        self.g1 = g1
        self.m = g1.model
        self.d = mujoco.MjData(self.m)
        self.site = {n: g1.site(n) for n in ("head", *WRISTS)}
        self.foot = {n: mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, n) for n in FOOT_SITES}
        self.dof = g1.joint_dof
        self.qadr = g1.joint_qpos
        self._jp = np.zeros((3, self.m.nv))
        self._jr = np.zeros((3, self.m.nv))
        self.total_mass = float(self.m.body_subtreemass[g1.root_body])

    def update(self, q: np.ndarray, dq: np.ndarray, base_pos: np.ndarray, base_quat: np.ndarray,
               base_linvel: np.ndarray, base_angvel_body: np.ndarray) -> None:
        d = self.d
        d.qpos[0:3] = base_pos
        d.qpos[3:7] = base_quat
        d.qpos[self.qadr] = q
        d.qvel[0:3] = base_linvel
        d.qvel[3:6] = base_angvel_body
        d.qvel[self.dof] = dq
        # only what the controller needs (no collision detection / constraints: ~2x cheaper than
        # mj_fwdPosition + mj_fwdVelocity): kinematics, com frames, mass matrix, velocities, bias
        m = self.m
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 0, d.qfrc_bias)
        mujoco.mj_subtreeVel(m, d)

    # frames ------------------------------------------------------------------
    @property
    def root_pos_w(self) -> np.ndarray:
        return self.d.xpos[self.g1.root_body]

    @property
    def root_rot_w(self) -> np.ndarray:
        return self.d.xmat[self.g1.root_body].reshape(3, 3)

    def site_pose_w(self, sid: int) -> tuple[np.ndarray, np.ndarray]:
        return self.d.site_xpos[sid], self.d.site_xmat[sid].reshape(3, 3)

    def jac_site(self, sid: int) -> tuple[np.ndarray, np.ndarray]:
        """World-frame (3, nv) translational and rotational Jacobians of a site."""
        mujoco.mj_jacSite(self.m, self.d, self._jp, self._jr, sid)
        return self._jp.copy(), self._jr.copy()

    def com_w(self) -> np.ndarray:
        return self.d.subtree_com[self.g1.root_body].copy()

    def com_vel_w(self) -> np.ndarray:
        return self.d.subtree_linvel[self.g1.root_body].copy()

    def bias(self) -> np.ndarray:
        """(nv,) Coriolis + gravity generalized forces."""
        return self.d.qfrc_bias

    def mass_times(self, v: np.ndarray) -> np.ndarray:
        out = np.zeros(self.m.nv)
        mujoco.mj_mulM(self.m, self.d, out, v)
        return out


@dataclass
class IKTargets:
    """Targets of the reference IK, all in the root frame."""

    head_pos: np.ndarray
    head_rot: np.ndarray
    wrist_pos: np.ndarray  # (2, 3)
    wrist_rot: np.ndarray  # (2, 3, 3)
    foot_pos: np.ndarray  # (2, 3)
    foot_rot: np.ndarray  # (2, 3, 3)


@dataclass(frozen=True)
class IKConfig:
    """Damped-least-squares IK of the kinematic reference."""

    iterations: int = 2  # Newton iterations per control step
    damping: float = 0.03  # DLS damping lambda
    head_pos_weight: float = 0.5  # head position vs orientation weight (waist has only 3 DoF)
    wrist_rot_weight: float = 0.3  # [m/rad] orientation error scale in the wrist task
    posture_gain: float = 0.1  # null-space pull of the arms toward the nominal posture (per iteration)
    max_step: float = 0.25  # max joint change per iteration [rad]


class ReferenceIK:
    """Kinematic reference configuration ``q_ref`` (29) that tracks the targets, respecting limits."""

    def __init__(self, g1: G1Model, q_nominal: np.ndarray, config: IKConfig | None = None):
        self.cfg = config or IKConfig()
        self.g1 = g1
        self.m = g1.model
        self.d = mujoco.MjData(self.m)
        self.d.qpos[0:7] = [0, 0, 0, 1, 0, 0, 0]  # pelvis at the origin: positions are root-frame
        self.limits = JointLimits.of(g1)
        self.q_nominal = np.asarray(q_nominal, float).copy()
        self.q = self.q_nominal.copy()
        self.site = {n: g1.site(n) for n in ("head", *WRISTS)}
        self.foot = [mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, n) for n in FOOT_SITES]
        self._jp = np.zeros((3, self.m.nv))
        self._jr = np.zeros((3, self.m.nv))
        self._eye6 = np.eye(6)
        jd = g1.joint_dof
        if not np.array_equal(jd, np.arange(jd[0], jd[0] + 29)):
            raise ValueError("ReferenceIK expects the 29 joint dofs to be contiguous in the model")
        sl = lambda idx: slice(int(jd[idx[0]]), int(jd[idx[-1]]) + 1)  # noqa: E731
        self._dof_waist = sl(WAIST)
        self._dof_arms = (sl(LEFT_ARM), sl(RIGHT_ARM))
        self._dof_legs = (sl(LEFT_LEG), sl(RIGHT_LEG))
        self._last_targets: list = [None] * 5
        self._last_err = [np.inf] * 5
        self._forward()

    def reset(self, q: np.ndarray | None = None) -> None:
        self.q = (self.q_nominal if q is None else np.asarray(q, float)).copy()
        self._last_targets: list = [None] * 5
        self._last_err = [np.inf] * 5
        self._forward()

    def _forward(self) -> None:
        self.d.qpos[self.g1.joint_qpos] = self.q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)

    def pose_r(self, sid: int) -> tuple[np.ndarray, np.ndarray]:
        return self.d.site_xpos[sid].copy(), self.d.site_xmat[sid].reshape(3, 3).copy()

    def _task(self, sid: int, p_des, R_des, dofs: slice, rot_w: float, pos_w: float = 1.0):
        mujoco.mj_jacSite(self.m, self.d, self._jp, self._jr, sid)
        n = dofs.stop - dofs.start
        J = np.empty((6, n))
        J[0:3] = self._jp[:, dofs]
        J[3:6] = self._jr[:, dofs]
        if pos_w != 1.0:
            J[0:3] *= pos_w
        if rot_w != 1.0:
            J[3:6] *= rot_w
        e = np.empty(6)
        e[0:3] = pos_w * (p_des - self.d.site_xpos[sid])
        e[3:6] = rot_w * rot_error_w(R_des, self.d.site_xmat[sid])
        return J, e

    def solve(self, t: IKTargets) -> np.ndarray:
        """Damped-least-squares steps toward the targets; returns q_ref (29).

        Every chain takes one Newton step per call; a chain whose task error is still above
        ``1 mm`` takes up to ``iterations`` steps (e.g. a swing foot), so cost follows need.
        """
        c = self.cfg
        lam2 = c.damping**2
        eye6 = self._eye6
        # a chain whose target did not move and whose last error was small needs no work
        tvec = (t.head_pos, t.head_rot, t.wrist_pos[0], t.wrist_rot[0], t.wrist_pos[1], t.wrist_rot[1],
                t.foot_pos[0], t.foot_rot[0], t.foot_pos[1], t.foot_rot[1])
        active = [True] * 5
        for ch in range(5):
            last = self._last_targets[ch]
            if last is not None:
                still = float(np.abs(tvec[2 * ch] - last[0]).max()) < 1e-4 and \
                    float(np.abs(tvec[2 * ch + 1] - last[1]).max()) < 1e-4
                active[ch] = not (still and self._last_err[ch] < 1e-6)
            if active[ch]:  # remember the target this chain was last solved for
                self._last_targets[ch] = (np.array(tvec[2 * ch], copy=True), np.array(tvec[2 * ch + 1], copy=True))
        for _it in range(c.iterations):
            dq = np.zeros(29)
            err = [0.0] * 5
            if active[0]:
                J, e = self._task(self.site["head"], t.head_pos, t.head_rot, self._dof_waist, 1.0, c.head_pos_weight)
                dq[WAIST] = J.T @ np.linalg.solve(J @ J.T + lam2 * eye6, e)
                err[0] = float(e @ e)
            for k, name in enumerate(WRISTS):
                if not active[1 + k]:
                    continue
                cols = ARMS[k]
                J, e = self._task(self.site[name], t.wrist_pos[k], t.wrist_rot[k], self._dof_arms[k],
                                  c.wrist_rot_weight)
                sol = np.linalg.solve(J @ J.T + lam2 * eye6, np.column_stack([e, J]))
                post = c.posture_gain * (self.q_nominal[cols] - self.q[cols])
                # step + null-space posture (elbow swivel) toward the nominal arm posture
                dq[cols] = J.T @ sol[:, 0] + post - J.T @ (sol[:, 1:] @ post)
                err[1 + k] = float(e @ e)
            for k in range(2):
                if not active[3 + k]:
                    continue
                J, e = self._task(self.foot[k], t.foot_pos[k], t.foot_rot[k], self._dof_legs[k], 1.0)
                dq[LEGS[6 * k: 6 * k + 6]] = J.T @ np.linalg.solve(J @ J.T + lam2 * eye6, e)
                err[3 + k] = float(e @ e)
            self.q = self.limits.clip(self.q + np.minimum(np.maximum(dq, -c.max_step), c.max_step))
            self._forward()
            for ch in range(5):
                if active[ch]:
                    self._last_err[ch] = err[ch]
            active = [a and er > 1e-6 for a, er in zip(active, err, strict=True)]  # |e| > 1 mm
            if not any(active):
                break
        return self.q.copy()
