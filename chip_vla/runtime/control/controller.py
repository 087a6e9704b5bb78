"""The compliant local controller (CHIP contract) — interface and the model-based implementation.

Contract (DESIGN.md): each control step takes 3-point targets in the root frame, per-hand
compliance ``c = 1/k`` [m/N], hand closure and base commands, plus proprioception, and returns
per-motor commands. Under an external force ``f`` at a wrist the steady-state displacement is
``c f`` (Hooke's law per hand); ``c = 0`` is the stiffest bounded mode.

Model-based implementation, per control step:

1. **Reference IK** (:class:`~chip_vla.runtime.control.kinematics.ReferenceIK`): ``q_ref`` tracking the
   (saturated) targets with the pelvis fixed — arms reach the wrists, the waist orients the head,
   the legs place the feet given by the lower-body planner. ``q_ref`` is kinematic: external
   forces do not move it, so it is the motion the robot *means* to make.
2. **Wrist impedance** on the actual state: ``tau = J_arm^T [K (x_d - x); K_r e_R]`` with ``K`` from
   ``1/k`` (isotropic, or unidirectional along a hand axis), null-space posture toward ``q_ref``,
   gravity/Coriolis compensation (``qfrc_bias``) and the feed-forward ``M qdd_ref`` of the
   reference's own motion — so the spring answers external force, not the robot's own dynamics.
3. **Waist**: stiff PD to ``q_ref`` plus the static load the arms' task forces put on it.
4. **Legs**: PD to the planner's IK + gravity/contact feed-forward (weight shared by the feet).

Integration: damping is the motors' ``kd`` term, which MuJoCo integrates implicitly
(``implicitfast``); the stiffness Jacobian is linearised into the motors' ``kp`` about the state
at the control step (``q_des = q``), so between control steps each joint still feels its own
diagonal share of the task stiffness at the physics rate; at steady state the law is exact.
"""

from __future__ import annotations

import logging
from typing import Protocol

import mujoco
import numpy as np

from chip_vla.layout import COMPLIANCE_MAX, COMPLIANCE_MIN
from chip_vla.runtime.control.config import (
    ControllerConfig,
    ControllerDiagnostics,
    ImpedanceConfig,
    ReachEnvelope,
    clamp_compliance,
)
from chip_vla.runtime.control.kinematics import (
    ARMS,
    LEFT_LEG,
    LEGS,
    RIGHT_LEG,
    WAIST,
    WRISTS,
    IKTargets,
    ReferenceIK,
    RobotState,
    rot_error_w,
)
from chip_vla.runtime.control.locomotion import LowerBodyPlanner, PlannerOutput, yaw_of
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio, ThreePoint
from chip_vla.runtime.g1 import G1Model

__all__ = ["ControllerConfig", "ControllerDiagnostics", "ImpedanceConfig", "LocalController", "ModelBasedController",
           "ReachEnvelope", "StepDiagnostics", "clamp_compliance"]
log = logging.getLogger(__name__)


class StepDiagnostics(Protocol):
    """What a controller reports about its last step (read by the control loop, experts and logs)."""

    planner: PlannerOutput | None  # the lower-body plan (None: the controller has no separate planner)
    saturated: np.ndarray  # (29,) bool: command beyond the motor effort limit
    warnings: list[str]  # e.g. a rejected NaN command, a clamped 1/k
    target_clipped: np.ndarray  # (3,) bool: head / left / right target saturated to the reach envelope


class LocalController(Protocol):
    """One interface for every backend (model-based, learned ONNX, robot).

    ``step`` is called every ``control_dt`` seconds; the loop (:class:`~chip_vla.runtime.sim.loop.SimControlLoop`
    or the robot session) derives its physics substeps from it. ``diag`` is ``None`` before the first step.
    """

    diag: StepDiagnostics | None

    @property
    def control_dt(self) -> float: ...

    def reset(self, proprio: Proprio) -> None: ...

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand: ...

    def current_targets(self) -> ThreePoint:
        """The 3-point poses (root frame) the controller holds now: a hold target after ``reset``."""
        ...

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        """Where wrist targets are saturated to: (2, 3) root-frame centres of the left / right reach spheres
        (the shoulders of the reference) and their radius [m]."""
        ...

    def path_pose(self) -> tuple[np.ndarray, float]:
        """The lower-body planner's smooth root path in the world: (xy (2,), yaw [rad]); no gait sway."""
        ...


class ModelBasedController:
    """Task-space impedance arms + IK waist + planner legs, on the MuJoCo model of the G1.

    ``config.impl`` picks the step's implementation: ``"compiled"`` (numba kernels,
    :mod:`chip_vla.runtime.control.compiled`) or ``"python"`` (the stages below, the reference oracle).
    """

    _warm = False  # the compiled kernels are loaded in this process (warm_up)

    def __init__(self, g1: G1Model, config: ControllerConfig | None = None, q_nominal: np.ndarray | None = None):
        self.cfg = config or ControllerConfig()
        self.g1 = g1
        self.state = RobotState(g1)
        qn = g1.home_qpos[g1.joint_qpos] if q_nominal is None else q_nominal
        self.ik = ReferenceIK(g1, qn, self.cfg.ik)
        # foot-site height above the floor when standing flat at the keyframe
        d = mujoco.MjData(g1.model)
        d.qpos[:] = g1.home_qpos
        mujoco.mj_kinematics(g1.model, d)
        fs = [mujoco.mj_name2id(g1.model, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("left_foot", "right_foot")]
        sole = min(d.geom_xpos[i][2] - g1.model.geom_size[i][0] for i in range(g1.model.ngeom)
                   if "foot" in g1.model.geom(i).name and g1.model.geom_bodyid[i] > 0)
        self.foot_site_height = float(np.mean([d.site_xpos[i][2] for i in fs]) - sole)
        self.planner = LowerBodyPlanner(self.cfg.planner, self.foot_site_height)
        self.effort = np.array([m.effort_limit for m in g1.motors])
        # reach is measured from the shoulders of the current reference (they move with the waist)
        self._shoulder_bodies = [g1.body(f"{s}_shoulder_pitch_link") for s in ("left", "right")]
        self.diag: ControllerDiagnostics | None = None
        self._q_ref_prev: np.ndarray | None = None
        self._dq_ref_prev = np.zeros(29)
        self._ddq_ref = np.zeros(29)
        self._last_valid: ControlInput | None = None
        r = self.cfg.reach
        self._reach_lo, self._reach_hi = np.array(r.lo), np.array(r.hi)
        self._head_lo, self._head_hi = np.array(r.head_lo), np.array(r.head_hi)
        self._eye3, self._eye6, self._eye7 = np.eye(3), np.eye(6), np.eye(7)
        self._leg_kp = np.tile(self.cfg.leg_kp, 2)
        self._leg_kd = np.tile(self.cfg.leg_kd, 2)
        self._damper_target = np.zeros((2, 3))
        self._prev_cmd_wrist = np.zeros((2, 3))
        self._compiled = None
        if self.cfg.impl == "compiled":
            from chip_vla.runtime.control.compiled import CompiledStep  # numba loads only when asked for

            self._compiled = CompiledStep(self)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, proprio: Proprio) -> None:
        self._update_state(proprio)
        self.ik.reset(proprio.q)
        feet = np.stack([self.state.d.site_xpos[self.state.foot[n]].copy() for n in ("left_foot", "right_foot")])
        feet[:, 2] = self.foot_site_height
        self.planner.reset(feet, yaw_of(self.state.root_rot_w), float(self.state.root_pos_w[2]))
        self._q_ref_prev = None
        self._dq_ref_prev[:] = 0
        self._ddq_ref[:] = 0
        self._last_valid = None
        for k, name in enumerate(WRISTS):
            p, _ = self.ik.pose_r(self.ik.site[name])
            self._damper_target[k] = p
            self._prev_cmd_wrist[k] = p
        if self._compiled is not None:
            self._compiled.reset()

    def warm_up(self) -> None:
        """Load the compiled kernels now (numba's disk cache, or a compile on first use), not at the first step.

        Runs one step of a scratch controller at the home pose; this controller's state is not touched.
        Loading holds the interpreter lock for ~0.5 s: on the robot it must happen before the 500 Hz command
        thread starts (:class:`~chip_vla.runtime.robot.control_loop.RobotControlLoop` calls it), or that thread
        skips ~250 ticks. Once per process; a no-op for ``impl = "python"``.
        """
        if self._compiled is None or ModelBasedController._warm:
            return
        g1 = self.g1
        q0 = g1.home_qpos
        pr = Proprio(q=q0[g1.joint_qpos].copy(), dq=np.zeros(29), base_pos=q0[0:3].copy(),
                     base_quat=q0[3:7].copy(), base_linvel=np.zeros(3), base_angvel=np.zeros(3))
        scratch = ModelBasedController(g1, self.cfg)
        scratch.reset(pr)
        scratch.step(ControlInput(scratch.current_targets(), np.full(2, COMPLIANCE_MIN), np.zeros(2)), pr)
        ModelBasedController._warm = True

    def current_targets(self) -> ThreePoint:
        """The 3-point poses of the reference (root frame): a hold target after reset."""
        pos, rot = [], []
        for n in ("head", *WRISTS):
            p, R = self.ik.pose_r(self.ik.site[n])
            pos.append(p)
            rot.append(R)
        return ThreePoint(np.array(pos), np.array(rot))

    @property
    def control_dt(self) -> float:
        return self.cfg.control_dt

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        # root frame: the IK's pelvis is the origin
        return np.array([self.ik.d.xpos[b] for b in self._shoulder_bodies]), float(self.cfg.reach.max_reach)

    def path_pose(self) -> tuple[np.ndarray, float]:
        return self.planner.path_xy.copy(), float(self.planner.path_yaw)

    def _update_state(self, pr: Proprio) -> None:
        self.state.update(pr.q, pr.dq, pr.base_pos, pr.base_quat, pr.base_linvel, pr.base_angvel)

    # ------------------------------------------------------------------ step
    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        cmd, comp, warnings = self._validate(cmd)
        if self._compiled is not None:
            return self._compiled.step(cmd, comp, proprio, warnings)
        self._update_state(proprio)
        targets, clipped = self._saturate(cmd.targets)
        self._damp(targets)
        plan, q_ref, dq_ref = self._plan_and_ik(cmd, targets)
        q = proprio.q
        bias, ff = self._dynamics_terms()
        kp, kd, tau, q_des = np.zeros(29), np.zeros(29), np.zeros(29), q.copy()
        stiff, waist_load, coupling = self._arm_impedance(comp, q, q_ref, bias, ff, kp, kd, tau)
        self._waist(q_ref, bias, ff, waist_load, q_des, kp, kd, tau)
        self._legs(plan, q_ref, q_des, kp, kd, tau)
        self.diag = ControllerDiagnostics(q_ref=q_ref, wrist_target_r=targets.pos[1:3].copy(), stiffness=stiff,
                                          saturated=np.abs(tau) > self.effort, target_clipped=clipped, planner=plan,
                                          warnings=warnings)
        return MotorCommand(q=q_des, dq=dq_ref.copy(), kp=kp, kd=kd, tau=tau, coupling=coupling)

    # stage 1 (both implementations) -------------------------------------------------------------
    def _validate(self, cmd: ControlInput) -> tuple[ControlInput, np.ndarray, list[str]]:
        """A non-finite command holds the last valid one; 1/k clamped to its range (with a warning)."""
        warnings: list[str] = []
        t = cmd.targets
        if not (np.isfinite(t.pos).all() and np.isfinite(t.rot).all() and np.isfinite(cmd.compliance).all()
                and np.isfinite(cmd.hands).all()):
            if self._last_valid is None:
                raise ValueError("first controller command contains NaN/inf; nothing valid to hold")
            warnings.append("non-finite command rejected: holding the last valid targets")
            cmd = self._last_valid
        else:
            self._last_valid = cmd
        comp, was_clamped = clamp_compliance(cmd.compliance)
        if was_clamped:
            warnings.append(f"compliance {np.round(cmd.compliance, 4).tolist()} clamped to "
                            f"[{COMPLIANCE_MIN}, {COMPLIANCE_MAX}] m/N")
            log.warning(warnings[-1])
        return cmd, comp, warnings

    # stage 2: saturate + damper -------------------------------------------------------------------
    def _saturate(self, t: ThreePoint) -> tuple[ThreePoint, np.ndarray]:
        """Head target to its box; wrist targets to their box and the reach sphere about each shoulder."""
        r = self.cfg.reach
        out = t.copy()
        clipped = np.zeros(3, bool)
        hp = np.minimum(np.maximum(out.pos[0], self._head_lo), self._head_hi)
        clipped[0] = bool(np.any(hp != out.pos[0]))
        out.pos[0] = hp
        for k in range(2):
            p = np.minimum(np.maximum(out.pos[1 + k], self._reach_lo), self._reach_hi)
            shoulder = self.ik.d.xpos[self._shoulder_bodies[k]]  # root frame (the IK's pelvis is the origin)
            v = p - shoulder
            n = float(np.linalg.norm(v))
            if n > r.max_reach:
                p = shoulder + v * (r.max_reach / n)
            clipped[1 + k] = bool(np.any(np.abs(p - out.pos[1 + k]) > 1e-9))
            out.pos[1 + k] = p
        return out, clipped

    def _damp(self, targets: ThreePoint) -> None:
        """Target damper g_t = a x_eef + (1 - a) g_{t-1} per hand (moves with the commanded target), in place."""
        st = self.state
        R_rw, p_rw = st.root_rot_w, st.root_pos_w
        for k, name in enumerate(WRISTS):
            a = self.cfg.impedance.damper_alpha[k]
            if a > 0:
                x_r = R_rw.T @ (st.d.site_xpos[st.site[name]] - p_rw)
                self._damper_target[k] += targets.pos[1 + k] - self._prev_cmd_wrist[k]
                self._damper_target[k] = a * x_r + (1 - a) * self._damper_target[k]
                self._prev_cmd_wrist[k] = targets.pos[1 + k].copy()
                targets.pos[1 + k] = self._damper_target[k]
            else:
                self._damper_target[k] = targets.pos[1 + k]
                self._prev_cmd_wrist[k] = targets.pos[1 + k].copy()

    # stage 3: plan + IK ---------------------------------------------------------------------------
    def _plan_and_ik(self, cmd: ControlInput, targets: ThreePoint):
        """Lower-body plan, reference IK q_ref, its rate dq_ref and the filtered qdd_ref."""
        cfg, st = self.cfg, self.state
        feet_meas = np.stack([st.d.site_xpos[st.foot[n]] for n in ("left_foot", "right_foot")])
        plan = self.planner.update(cmd.base, st.com_w(), st.com_vel_w(), st.root_pos_w, cfg.control_dt, feet_meas)
        ik_t = IKTargets(head_pos=targets.pos[0], head_rot=targets.rot[0], wrist_pos=targets.pos[1:3],
                         wrist_rot=targets.rot[1:3], foot_pos=plan.foot_pos_r, foot_rot=plan.foot_rot_r)
        q_ref = self.ik.solve(ik_t)
        dq_ref = np.zeros(29) if self._q_ref_prev is None else (q_ref - self._q_ref_prev) / cfg.control_dt
        ddq = (dq_ref - self._dq_ref_prev) / cfg.control_dt
        self._ddq_ref += cfg.accel_filter * (ddq - self._ddq_ref)
        self._q_ref_prev = q_ref.copy()
        self._dq_ref_prev = dq_ref.copy()
        return plan, q_ref, dq_ref

    def _dynamics_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """(29,) bias forces and the feed-forward M qdd_ref of the reference motion (legs excluded)."""
        st, dof = self.state, self.g1.joint_dof
        bias = st.bias()[dof]
        if not self.cfg.ff_accel:
            return bias, np.zeros(29)
        acc = np.zeros(self.g1.model.nv)
        acc[dof] = self._ddq_ref
        acc[dof[LEGS]] = 0.0
        return bias, st.mass_times(acc)[dof]

    # stage 4: arm impedance -----------------------------------------------------------------------
    def _arm_impedance(self, comp, q, q_ref, bias, ff, kp, kd, tau):
        """Task-space impedance per arm into kp, kd, tau (in place); returns stiffness, waist load, coupling."""
        imp, st, dof = self.cfg.impedance, self.state, self.g1.joint_dof
        R_rw, p_rw = st.root_rot_w, st.root_pos_w
        stiff, waist_load = np.zeros(2), np.zeros(3)
        coupling: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for k, (name, cols) in enumerate(zip(WRISTS, ARMS, strict=True)):
            sid = st.site[name]
            x_w, R_w = st.site_pose_w(sid)
            p_ref_r, R_ref_r = self.ik.pose_r(self.ik.site[name])
            # desired pose: the reachable reference pose, expressed in the world via the actual root
            x_d = p_rw + R_rw @ p_ref_r
            R_d = R_rw @ R_ref_r
            c = float(comp[k])
            k_c = imp.k_max if c <= 1.0 / imp.k_max else 1.0 / c
            stiff[k] = k_c
            if imp.unidirectional:
                ax = np.asarray(imp.axis, float)
                n = R_w @ (ax[3 * k:3 * k + 3] if ax.size == 6 else ax)
                n /= np.linalg.norm(n)
                P = np.outer(n, n)
                K = k_c * P + (imp.cross_stiffness or imp.k_max) * (self._eye3 - P)
            else:
                K = k_c * self._eye3
            jp, jr = st.jac_site(sid)
            Jp, Jr = jp[:, dof[cols]], jr[:, dof[cols]]
            F = K @ (x_d - x_w)
            fn = float(np.linalg.norm(F))
            if fn > imp.max_force:  # bounded spring force (a stiff switch far from the target)
                F *= imp.max_force / fn
            M_rot = imp.k_rot * rot_error_w(R_d, R_w)
            tau_task = Jp.T @ F + Jr.T @ M_rot
            # (near-)exact projector onto the null space of J: a visibly regularised one (1e-4) leaked
            # ~1 N into the task near singular directions and broke the law by 20 %
            J = np.vstack([Jp, Jr])
            N = self._eye7 - J.T @ np.linalg.solve(J @ J.T + 1e-10 * self._eye6, J)
            tau_null = N @ (imp.null_stiffness * (q_ref[cols] - q[cols]))
            tau[cols] = tau_task + tau_null + bias[cols] + ff[cols]
            # linearised stiffness and the damping law as motor gains
            Kq = Jp.T @ K @ Jp + imp.k_rot * (Jr.T @ Jr) + imp.null_stiffness * N
            kp[cols] = np.maximum(np.diag(Kq), 0.0)
            d_lin = 2.0 * imp.zeta * np.sqrt(np.diag(K) * imp.eff_mass)  # per world axis
            Dq = Jp.T @ (d_lin[:, None] * Jp) + imp.rot_damping * (Jr.T @ Jr) + imp.min_joint_damping * N
            kd[cols] = np.diag(Dq)
            C, E = Kq.copy(), Dq.copy()
            np.fill_diagonal(C, 0.0)
            np.fill_diagonal(E, 0.0)
            coupling.append((cols, C, E))
            # static load the task force puts on the waist
            waist_load += jp[:, dof[WAIST]].T @ F + jr[:, dof[WAIST]].T @ M_rot
        return stiff, waist_load, coupling

    # stage 5: waist -------------------------------------------------------------------------------
    def _waist(self, q_ref, bias, ff, waist_load, q_des, kp, kd, tau) -> None:
        """Stiff PD to the head IK + the arms' load compensation (in place)."""
        w = WAIST
        q_des[w] = q_ref[w]
        kp[w] = self.cfg.waist_kp
        kd[w] = self.cfg.waist_kd
        tau[w] = bias[w] + ff[w] + waist_load

    # stage 6: legs --------------------------------------------------------------------------------
    def _legs(self, plan: PlannerOutput, q_ref, q_des, kp, kd, tau) -> None:
        """PD to the planner IK + gravity/contact feed-forward (in place)."""
        q_des[LEGS] = q_ref[LEGS]
        kp[LEGS] = self._leg_kp
        kd[LEGS] = self._leg_kd
        tau[LEGS] = self._leg_feedforward(plan)[LEGS]

    def _leg_feedforward(self, plan: PlannerOutput) -> np.ndarray:
        """Leg torques that hold the body's weight, shared by the feet in contact."""
        st = self.state
        dof = self.g1.joint_dof
        W = st.total_mass * 9.81
        com = st.com_w()
        feet = [st.d.site_xpos[st.foot[n]] for n in ("left_foot", "right_foot")]
        if plan.stepping and self.planner.swing >= 0:
            share = np.zeros(2)
            share[1 - self.planner.swing] = 1.0
        else:
            a, b = feet[0][:2], feet[1][:2]
            ab = b - a
            s = min(max(float(np.dot(com[:2] - a, ab)) / max(float(np.dot(ab, ab)), 1e-6), 0.0), 1.0)
            share = np.array([1.0 - s, s])
        tau = st.bias()[dof].copy()
        for k, n in enumerate(("left_foot", "right_foot")):
            jp, _ = st.jac_site(st.foot[n])
            tau -= jp[2, dof] * (share[k] * W)
        out = np.zeros(29)
        out[LEFT_LEG] = tau[LEFT_LEG]
        out[RIGHT_LEG] = tau[RIGHT_LEG]
        return out
