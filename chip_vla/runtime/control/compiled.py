"""The compiled controller step: the stages of :class:`ModelBasedController` as numba kernels.

``ControllerConfig.impl = "compiled"`` (the default) runs the state update, target saturation and
damper, the lower-body planner, the reference IK and the impedance / waist / leg command in the kernels
of :mod:`.kernels`, :mod:`.planner_kernel` and :mod:`.impedance_kernel`, on preallocated buffers and the
controller's own MuJoCo datas (the ``state`` and ``ik`` datas stay the ones every reader sees). The
planner's state is a vector while the kernels run, taken from the
:class:`~chip_vla.runtime.control.locomotion.LowerBodyPlanner` at ``reset`` and written back to it after
every step (the loop and the experts read it there). Command validation and the 1/k clamp are shared
with the reference. The
kernels compile once (numba, cached to disk next to the modules or in numba's user cache; a progress
line says so) and are then loaded in well under a second. ``impl = "python"`` is the reference oracle
the parity tests compare against.

Per step the hot path allocates nothing; the returned :class:`MotorCommand` and diagnostics are fresh
copies (callers keep them).
"""

from __future__ import annotations

import glob
import os
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from chip_vla.runtime.control import impedance_kernel as ik_k
from chip_vla.runtime.control import kernels as k
from chip_vla.runtime.control import planner_kernel as pk
from chip_vla.runtime.control.config import ControllerDiagnostics
from chip_vla.runtime.control.kinematics import ARMS, FOOT_SITES, WRISTS
from chip_vla.runtime.control.locomotion import PlannerOutput
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio

if TYPE_CHECKING:
    from chip_vla.runtime.control.controller import ModelBasedController

_KERNELS = (k.update_state, k.saturate_and_damp, pk.planner_update, k.ik_solve, ik_k.reference_rates, ik_k.command)
_READY = False


def _announce_compile() -> None:
    """One progress line while the kernels compile (first use) or load from numba's disk cache."""
    global _READY
    if _READY:
        return
    missing = []
    for fn in _KERNELS:
        cache = getattr(fn, "_cache", None)
        path = getattr(cache, "cache_path", None)
        stem = f"{fn.py_func.__module__.rsplit('.', 1)[-1]}.{fn.py_func.__qualname__}-"
        if path is None or not glob.glob(os.path.join(path, stem + "*.nbi")):
            missing.append(fn.py_func.__name__)
    if missing:
        where = getattr(getattr(_KERNELS[0], "_cache", None), "cache_path", None)
        probe = where
        while probe and not os.path.isdir(probe):
            probe = os.path.dirname(probe)
        if where and probe and os.access(probe, os.W_OK):
            note = f"first use; cached in {where}"
        else:
            note = (f"the cache {where or '(none)'} is not writable: compiled in memory every run; set "
                    f"NUMBA_CACHE_DIR to a writable directory")
        print(f"chip_vla: compiling the controller step (numba, {note}) ...", end="", file=sys.stderr, flush=True)
    _READY = True
    if missing:
        _announce_compile.t0 = time.perf_counter()  # type: ignore[attr-defined]


def _announce_done() -> None:
    t0 = getattr(_announce_compile, "t0", None)
    if t0 is not None:
        print(f" done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        _announce_compile.t0 = None  # type: ignore[attr-defined]


class CompiledStep:
    """Buffers, packed parameters and the kernel calls of one controller (one per ModelBasedController)."""

    def __init__(self, ctrl: ModelBasedController):
        self.c = ctrl
        g1, st, ik = ctrl.g1, ctrl.state, ctrl.ik
        m = g1.model
        nv = m.nv
        jq, jd = g1.joint_qpos, g1.joint_dof
        if not (np.array_equal(jq, np.arange(jq[0], jq[0] + 29)) and np.array_equal(jd, np.arange(jd[0], jd[0] + 29))):
            raise ValueError("the compiled controller expects the 29 joints' qpos/dof addresses to be contiguous; "
                             "use ControllerConfig(impl='python')")
        self.qadr0, self.dof0 = int(jq[0]), int(jd[0])
        self.m_ptr, self.sd_ptr, self.id_ptr = m._address, st.d._address, ik.d._address
        sd, idd = st.d, ik.d
        # views of the datas (fixed for their lifetime)
        self.s = (sd.qpos, sd.qvel, sd.qfrc_bias, sd.site_xpos, sd.site_xmat, sd.xpos, sd.xmat, sd.subtree_com)
        self.i = (idd.qpos, idd.site_xpos, idd.site_xmat, idd.xpos)
        self.root = int(g1.root_body)
        self.wrist = np.array([st.site[n] for n in WRISTS], np.int32)
        self.feet = np.array([st.foot[n] for n in FOOT_SITES], np.int32)
        self.ik_sites = np.array([ik.site["head"], *[ik.site[n] for n in WRISTS], *ik.foot], np.int32)
        self.shoulder_ids = np.array(ctrl._shoulder_bodies, np.int64)
        self.effort = np.ascontiguousarray(ctrl.effort, float)
        self.ids = np.array([self.root, *self.wrist, *self.feet, -1], np.int64)
        f = np.zeros
        # state between steps
        self.last_t, self.has_last, self.last_err = f((5, 12)), f(5, np.bool_), f(5)
        self.q_prev, self.dq_prev, self.ddq = f(29), f(29), f(29)
        self.has_prev = False
        self.S = ctrl.planner.as_vector()
        self.foot_h = float(ctrl.planner.foot_h)
        self.base, self.feet_x, self.plan_out, self.plan_ws = f(4), f((2, 3)), f(6), f(12)
        # per-step buffers
        self.tpos, self.clipped, self.p3 = f((3, 3)), f(3, np.bool_), f(3)
        self.shoulders, self.wrist_x = f((2, 3)), f((2, 3))
        self.tp5, self.tr5 = f((5, 3)), f((5, 3, 3))
        self.dq_ref = f(29)
        self.out = (f(29), f(29), f(29), f(29), f(29), f((2, 7, 7)), f((2, 7, 7)), f(2), f(29, np.bool_))
        self.ik_ws = (f((3, nv)), f((3, nv)), f((6, 7)), f(6), f((6, 6)), f((6, 8)), f((6, 6)), f(29), f((3, 4)),
                      f(3), f(7), f(6), f(5, np.bool_), f(5))
        self.cmd_ws = (f((3, nv)), f((3, nv)), f(nv), f(nv), f(29), f(29), f((3, 3)), f(3), f(9), f(3), f(3),
                       f((6, 7)), f((6, 6)), f((6, 7)), f((6, 6)), f((7, 7)), f((7, 7)), f((7, 7)), f(29), f((3, 4)))
        self._ik_cfg = self._imp_cfg = self._plan_cfg = None
        self._reach_src = None

    def reset(self) -> None:
        self.has_last[:] = False
        self.last_err[:] = np.inf
        self.has_prev = False
        self.dq_prev[:] = 0.0
        self.ddq[:] = 0.0
        self.S = self.c.planner.as_vector()

    def sync_from(self, ref: ModelBasedController) -> None:
        """Take every piece of state between steps from another controller of the same model (e.g. the
        Python reference): IK configuration and chain memory, planner, reference rates, damper, last valid
        command. The parity tests use it to compare single steps from identical states."""
        c = self.c
        c.ik.q = np.array(ref.ik.q, float)
        c.ik._forward()
        for ch, t in enumerate(ref.ik._last_targets):
            self.has_last[ch] = t is not None
            if t is not None:
                self.last_t[ch, 0:3], self.last_t[ch, 3:12] = t[0], np.asarray(t[1]).ravel()
        self.last_err[:] = ref.ik._last_err
        c.planner.load_vector(ref.planner.as_vector())
        self.S = c.planner.as_vector()
        self.has_prev = ref._q_ref_prev is not None
        if self.has_prev:
            self.q_prev[:] = ref._q_ref_prev
        self.dq_prev[:] = ref._dq_ref_prev
        self.ddq[:] = ref._ddq_ref
        c._damper_target[:] = ref._damper_target
        c._prev_cmd_wrist[:] = ref._prev_cmd_wrist
        c._last_valid = ref._last_valid

    def _pack(self) -> None:
        """Parameters as float arrays, re-read when a config object is replaced (e.g. ``ik.cfg`` in experiments)."""
        c = self.c
        if c.ik.cfg is not self._ik_cfg:
            ic = self._ik_cfg = c.ik.cfg
            self.ik_prm = np.array([ic.iterations, ic.damping, ic.head_pos_weight, ic.wrist_rot_weight,
                                    ic.posture_gain, ic.max_step], float)
            self.lower, self.upper = c.ik.limits.lower.astype(float), c.ik.limits.upper.astype(float)
            self.q_nom = np.ascontiguousarray(c.ik.q_nominal, float)
        if c.planner.cfg is not self._plan_cfg:
            self._plan_cfg = c.planner.cfg
            self.plan_prm = np.array([getattr(c.planner.cfg, n) for n in pk.PARAMS], float)
            self.foot_h = float(c.planner.foot_h)
        if c.cfg is not self._imp_cfg:
            cfg = self._imp_cfg = c.cfg
            im = cfg.impedance
            self.imp = np.array([im.k_max, im.k_rot, im.max_force, im.zeta, im.rot_damping, im.eff_mass,
                                 im.min_joint_damping, im.null_stiffness, float(im.unidirectional),
                                 im.cross_stiffness or im.k_max], float)
            self.axis = np.array(im.axis, float).ravel()  # (3,) both hands, or (6,) left then right
            self.alpha = np.array(im.damper_alpha, float)
            self.gains = np.array([cfg.waist_kp, cfg.waist_kd, float(cfg.ff_accel), c.state.total_mass], float)
            self.leg_kp, self.leg_kd = np.ascontiguousarray(c._leg_kp, float), np.ascontiguousarray(c._leg_kd, float)
            r = cfg.reach
            self.reach = (np.array(r.head_lo, float), np.array(r.head_hi, float), np.array(r.lo, float),
                          np.array(r.hi, float), float(r.max_reach))

    def step(self, cmd: ControlInput, comp: np.ndarray, pr: Proprio, warnings: list[str]) -> MotorCommand:
        c = self.c
        self._pack()
        _announce_compile()
        qpos, qvel, bias, sxpos, sxmat, xpos, xmat, scom = self.s
        iqpos, isxpos, isxmat, ixpos = self.i
        f64 = np.ascontiguousarray
        k.update_state(self.m_ptr, self.sd_ptr, qpos, qvel, bias, f64(pr.q, float), f64(pr.dq, float),
                       f64(pr.base_pos, float), f64(pr.base_quat, float), f64(pr.base_linvel, float),
                       f64(pr.base_angvel, float), self.qadr0, self.dof0)
        # saturation + target damper (root frame)
        self.tpos[:] = cmd.targets.pos
        self.shoulders[:] = ixpos[self.shoulder_ids]
        self.wrist_x[:] = sxpos[self.wrist]
        hlo, hhi, rlo, rhi, rmax = self.reach
        k.saturate_and_damp(self.tpos, self.clipped, hlo, hhi, rlo, rhi, rmax, self.shoulders, self.alpha,
                            c._damper_target, c._prev_cmd_wrist, xpos[self.root], xmat[self.root], self.wrist_x,
                            self.p3)
        # lower-body plan and reference IK
        b = cmd.base
        self.base[0], self.base[1], self.base[2], self.base[3] = b.vx, b.vy, b.yaw_rate, b.height
        self.feet_x[:] = sxpos[self.feet]
        foot_pos_r, foot_rot_r = np.empty((2, 3)), np.empty((2, 3, 3))  # kept by PlannerOutput
        po = self.plan_out
        pk.planner_update(self.S, self.plan_prm, self.foot_h, self.base, scom[self.root], c.state.d.subtree_linvel[
            self.root], xpos[self.root], c.cfg.control_dt, self.feet_x, foot_pos_r, foot_rot_r, po, self.plan_ws)
        c.planner.load_vector(self.S)
        plan = PlannerOutput(foot_pos_r, foot_rot_r, po[0:3].copy(), float(po[3]), float(po[4]), bool(po[5]))
        self.tp5[0:3] = self.tpos
        self.tp5[3:5] = plan.foot_pos_r
        self.tr5[0:3] = cmd.targets.rot
        self.tr5[3:5] = plan.foot_rot_r
        q_ik = c.ik.q
        if not (q_ik.flags.c_contiguous and q_ik.dtype == np.float64):
            q_ik = c.ik.q = np.ascontiguousarray(q_ik, float)
        k.ik_solve(self.m_ptr, self.id_ptr, iqpos, isxpos, isxmat, q_ik, self.q_nom, self.lower, self.upper,
                   self.qadr0, self.dof0, self.ik_sites, self.tp5, self.tr5, self.last_t, self.has_last,
                   self.last_err, self.ik_prm, *self.ik_ws)
        ik_k.reference_rates(q_ik, self.q_prev, self.dq_ref, self.dq_prev, self.ddq, self.has_prev,
                             c.cfg.control_dt, c.cfg.accel_filter)
        self.has_prev = True
        self.ids[5] = c.planner.swing if (plan.stepping and c.planner.swing >= 0) else -1
        q_des, dq_des, kp, kd, tau, C, E, stiff, sat = self.out
        ik_k.command(self.m_ptr, self.sd_ptr, bias, sxpos, sxmat, xpos, xmat, scom, isxpos, isxmat,
                     f64(pr.q, float), q_ik, self.dq_ref, self.ddq, f64(comp, float), self.ids, self.dof0, self.imp,
                     self.axis, self.gains, self.leg_kp, self.leg_kd, self.effort, *self.out, *self.cmd_ws)
        _announce_done()
        c.diag = _diagnostics(q_ik.copy(), self.tpos[1:3].copy(), stiff.copy(), sat.copy(), self.clipped.copy(),
                              plan, warnings)
        coupling = [(ARMS[0], C[0].copy(), E[0].copy()), (ARMS[1], C[1].copy(), E[1].copy())]
        return MotorCommand(q=q_des.copy(), dq=dq_des.copy(), kp=kp.copy(), kd=kd.copy(), tau=tau.copy(),
                            coupling=coupling)


def _diagnostics(q_ref, wrist_target_r, stiffness, saturated, clipped, plan, warnings) -> ControllerDiagnostics:
    return ControllerDiagnostics(q_ref=q_ref, wrist_target_r=wrist_target_r, stiffness=stiffness, saturated=saturated,
                                 target_clipped=clipped, planner=plan, warnings=warnings)
