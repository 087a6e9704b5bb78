"""Numba kernel of the controller's command stages: arm impedance, waist, legs (compiled path).

Follows :meth:`ModelBasedController._arm_impedance`, ``_waist`` and ``_legs`` (the Python reference)
operation by operation; see :mod:`chip_vla.runtime.control.kernels` for conventions.
"""

from __future__ import annotations

import math

from chip_vla.runtime.control.kernels import _jit, _normal_matrix, chol_solve, clipf, rot_error
from chip_vla.runtime.control.mjc import mj_jacSite, mj_mulM

_ARM0 = (15, 22)
_G = 9.81


@_jit
def reference_rates(q_ref, q_prev, dq_ref, dq_prev, ddq_ref, has_prev, dt, accel_filter):
    """dq_ref by finite difference of q_ref, and the low-pass filtered qdd_ref (state in q_prev, dq_prev)."""
    for j in range(29):
        dq_ref[j] = (q_ref[j] - q_prev[j]) / dt if has_prev else 0.0
        ddq = (dq_ref[j] - dq_prev[j]) / dt
        ddq_ref[j] += accel_filter * (ddq - ddq_ref[j])
        q_prev[j] = q_ref[j]
        dq_prev[j] = dq_ref[j]


@_jit
def command(m, d, qfrc_bias, site_xpos, site_xmat, xpos, xmat, subtree_com, ik_site_xpos, ik_site_xmat,
            q, q_ref, dq_ref, ddq_ref, comp, ids, dof0, imp, axis, gains, leg_kp, leg_kd, effort,
            q_des, dq_des, kp, kd, tau, C, E, stiff, saturated,
            jp, jr, acc, mv, ff, bias, K, v3, Rd, F, Mr, J, A, S, L, N, Kq, Dq, tt, quat):
    # scratch: jp, jr (3, nv); acc, mv (nv); ff, bias, tt (29); K (3, 3); v3, F, Mr (3); Rd (9); J, S (6, 7);
    # A, L (6, 6); N, Kq, Dq (7, 7); quat (3, 4)
    """The motor command of one control step, from the updated state data and the solved reference.

    ids: root body, left/right wrist site, left/right foot site, swing foot (-1: none, or not stepping);
    imp: k_max, k_rot, max_force, zeta, rot_damping, eff_mass, min_joint_damping, null_stiffness,
    unidirectional (0/1), cross-axis stiffness of the unidirectional mode; gains: waist_kp, waist_kd, ff_accel (0/1), total_mass.
    Outputs q_des, dq_des, kp, kd, tau (29), C, E (2, 7, 7) coupling, stiff (2), saturated (29).
    """
    root = ids[0]
    nv = acc.shape[0]
    for i in range(nv):
        acc[i] = 0.0
    for j in range(29):
        bias[j] = qfrc_bias[dof0 + j]
        acc[dof0 + j] = ddq_ref[j] if j >= 12 else 0.0
        ff[j] = 0.0
    if gains[2] != 0.0:
        mj_mulM(m, d, mv.ctypes.data, acc.ctypes.data)
        for j in range(29):
            ff[j] = mv[dof0 + j]
    for j in range(29):
        q_des[j] = q[j]
        dq_des[j] = dq_ref[j]
    k_max = imp[0]
    Rw = xmat[root]
    pw = xpos[root]
    waist_load0 = 0.0
    waist_load1 = 0.0
    waist_load2 = 0.0
    for k in range(2):
        sid = ids[1 + k]
        c0 = _ARM0[k]
        xw = site_xpos[sid]
        Rc = site_xmat[sid]
        pr = ik_site_xpos[sid]
        Rr = ik_site_xmat[sid]
        for i in range(3):  # desired pose in the world via the actual root
            s = 0.0
            for j in range(3):
                s += Rw[3 * i + j] * pr[j]
                t = 0.0
                for r in range(3):
                    t += Rw[3 * i + r] * Rr[3 * r + j]
                Rd[3 * i + j] = t
            v3[i] = pw[i] + s
        c = comp[k]
        k_c = k_max if c <= 1.0 / k_max else 1.0 / c
        stiff[k] = k_c
        if imp[8] != 0.0:
            a0 = 3 * k if axis.shape[0] == 6 else 0  # per-hand axes (6,) or one for both hands (3,)
            nn = 0.0
            for i in range(3):
                s = 0.0
                for j in range(3):
                    s += Rc[3 * i + j] * axis[a0 + j]
                tt[i] = s
                nn += s * s
            nn = math.sqrt(nn)
            for i in range(3):
                tt[i] /= nn
            for i in range(3):
                for j in range(3):
                    P = tt[i] * tt[j]
                    K[i, j] = k_c * P + imp[9] * ((1.0 if i == j else 0.0) - P)
        else:
            for i in range(3):
                for j in range(3):
                    K[i, j] = k_c * (1.0 if i == j else 0.0)
        mj_jacSite(m, d, jp.ctypes.data, jr.ctypes.data, sid)
        for i in range(3):
            for j in range(7):
                J[i, j] = jp[i, dof0 + c0 + j]
                J[3 + i, j] = jr[i, dof0 + c0 + j]
        fn = 0.0
        for i in range(3):
            s = 0.0
            for j in range(3):
                s += K[i, j] * (v3[j] - xw[j])
            F[i] = s
            fn += s * s
        fn = math.sqrt(fn)
        if fn > imp[2]:  # bounded spring force
            for i in range(3):
                F[i] *= imp[2] / fn
        rot_error(Rd.ctypes.data, Rc, quat[0], quat[1], quat[2, 0:3], Mr)
        for i in range(3):
            Mr[i] = imp[1] * Mr[i]
        # (near-)exact null-space projector N = I - J^T (J J^T + 1e-10 I)^-1 J
        _normal_matrix(J, 7, 1e-10, A)
        for i in range(6):
            for j in range(7):
                S[i, j] = J[i, j]
        chol_solve(A, S, 6, 7, L)
        for a in range(7):
            for b in range(7):
                s = 0.0
                for i in range(6):
                    s += J[i, a] * S[i, b]
                N[a, b] = (1.0 if a == b else 0.0) - s
        for a in range(7):
            tt[a] = imp[7] * (q_ref[c0 + a] - q[c0 + a])
        d0 = 2.0 * imp[3] * math.sqrt(K[0, 0] * imp[5])
        d1 = 2.0 * imp[3] * math.sqrt(K[1, 1] * imp[5])
        d2 = 2.0 * imp[3] * math.sqrt(K[2, 2] * imp[5])
        for a in range(7):
            task = (J[0, a] * F[0] + J[1, a] * F[1] + J[2, a] * F[2]) + \
                (J[3, a] * Mr[0] + J[4, a] * Mr[1] + J[5, a] * Mr[2])
            s = 0.0
            for b in range(7):
                s += N[a, b] * tt[b]
            tau[c0 + a] = task + s + bias[c0 + a] + ff[c0 + a]
            for b in range(7):
                kk = 0.0  # (Jp^T K) Jp
                for i in range(3):
                    t = 0.0
                    for r in range(3):
                        t += J[r, a] * K[r, i]
                    kk += t * J[i, b]
                rr = J[3, a] * J[3, b] + J[4, a] * J[4, b] + J[5, a] * J[5, b]
                Kq[a, b] = kk + imp[1] * rr + imp[7] * N[a, b]
                dd = J[0, a] * (d0 * J[0, b]) + J[1, a] * (d1 * J[1, b]) + J[2, a] * (d2 * J[2, b])
                Dq[a, b] = dd + imp[4] * rr + imp[6] * N[a, b]
        for a in range(7):
            x = Kq[a, a]
            kp[c0 + a] = 0.0 if x < 0.0 else x
            kd[c0 + a] = Dq[a, a]
            for b in range(7):
                C[k, a, b] = 0.0 if a == b else Kq[a, b]
                E[k, a, b] = 0.0 if a == b else Dq[a, b]
        w0 = dof0 + 12  # static load the task force puts on the waist
        waist_load0 += (jp[0, w0] * F[0] + jp[1, w0] * F[1] + jp[2, w0] * F[2]) + \
            (jr[0, w0] * Mr[0] + jr[1, w0] * Mr[1] + jr[2, w0] * Mr[2])
        waist_load1 += (jp[0, w0 + 1] * F[0] + jp[1, w0 + 1] * F[1] + jp[2, w0 + 1] * F[2]) + \
            (jr[0, w0 + 1] * Mr[0] + jr[1, w0 + 1] * Mr[1] + jr[2, w0 + 1] * Mr[2])
        waist_load2 += (jp[0, w0 + 2] * F[0] + jp[1, w0 + 2] * F[1] + jp[2, w0 + 2] * F[2]) + \
            (jr[0, w0 + 2] * Mr[0] + jr[1, w0 + 2] * Mr[1] + jr[2, w0 + 2] * Mr[2])
    # waist: stiff PD to the head IK + load compensation
    for j in range(12, 15):
        q_des[j] = q_ref[j]
        kp[j] = gains[0]
        kd[j] = gains[1]
    tau[12] = bias[12] + ff[12] + waist_load0
    tau[13] = bias[13] + ff[13] + waist_load1
    tau[14] = bias[14] + ff[14] + waist_load2
    # legs: PD to the planner IK + the weight shared by the feet in contact
    W = gains[3] * _G
    com = subtree_com[root]
    fa = site_xpos[ids[3]]
    fb = site_xpos[ids[4]]
    swing = ids[5]
    if swing >= 0:
        sh0 = 1.0 if swing == 1 else 0.0
        sh1 = 1.0 if swing == 0 else 0.0
    else:
        ab0 = fb[0] - fa[0]
        ab1 = fb[1] - fa[1]
        den = ab0 * ab0 + ab1 * ab1
        den = 1e-6 if 1e-6 > den else den  # Python's max(den, 1e-6)
        s = clipf(((com[0] - fa[0]) * ab0 + (com[1] - fa[1]) * ab1) / den, 0.0, 1.0)
        sh0 = 1.0 - s
        sh1 = s
    for j in range(12):
        tt[j] = bias[j]
    for k in range(2):
        mj_jacSite(m, d, jp.ctypes.data, jr.ctypes.data, ids[3 + k])
        wk = (sh0 if k == 0 else sh1) * W
        for j in range(12):
            tt[j] -= jp[2, dof0 + j] * wk
    for j in range(12):
        q_des[j] = q_ref[j]
        kp[j] = leg_kp[j]
        kd[j] = leg_kd[j]
        tau[j] = tt[j]
    for j in range(29):
        saturated[j] = abs(tau[j]) > effort[j]
