"""Numba kernels of the compiled controller step (:mod:`chip_vla.runtime.control.compiled`).

Each kernel is the arithmetic of one stage of :class:`~chip_vla.runtime.control.controller.ModelBasedController`
written as loops over preallocated buffers, calling MuJoCo's own C functions (:mod:`.mjc`) for kinematics,
Jacobians, bias forces and mass-matrix products. The Python stages stay the reference: the kernels
follow them operation by operation (same comparisons, so NaN propagates the same way); results differ
only by floating-point rounding (the summation order of the small products and a Cholesky instead of
LAPACK's LU for the 6x6 solves). Joint indices: the 29 joints of ``chip_vla.layout.JOINT_NAMES``;
``dof0`` / ``qadr0`` are the model addresses of joint 0 (the 29 are contiguous).
"""

from __future__ import annotations

import logging
import math

from numba import njit

from chip_vla.runtime.control.mjc import (
    mj_comPos,
    mj_comVel,
    mj_crb,
    mj_jacSite,
    mj_kinematics,
    mj_rne,
    mj_subtreeVel,
    mju_mat2Quat,
    mju_subQuat,
)

log = logging.getLogger(__name__)


def _jit(fn):
    """``njit(cache=True)``; without a writable cache location numba refuses caching: compile in memory."""
    try:
        return njit(cache=True)(fn)
    except RuntimeError as e:  # "cannot cache function ...: no locator available"
        log.warning("numba cannot cache %s (%s); compiling in memory every run", fn.__name__, e)
        return njit(fn)


# joint groups (chip_vla.runtime.control.kinematics): start, length
_WAIST0, _ARM0, _LEG0 = 12, (15, 22), (0, 6)


@_jit
def clipf(x, lo, hi):
    """np.minimum(np.maximum(x, lo), hi) for lo <= hi (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@_jit
def _row(a, i):
    return a.ctypes.data + i * a.strides[0]


@_jit
def rot_error(Rd_ptr, Rc, qd, qc, el, out):
    """kinematics.rot_error_w: world rotation vector e with exp([e]) Rc = Rd. ``Rc`` (9,) contiguous."""
    mju_mat2Quat(qd.ctypes.data, Rd_ptr)
    mju_mat2Quat(qc.ctypes.data, Rc.ctypes.data)
    mju_subQuat(el.ctypes.data, qd.ctypes.data, qc.ctypes.data)
    for i in range(3):
        out[i] = Rc[3 * i] * el[0] + Rc[3 * i + 1] * el[1] + Rc[3 * i + 2] * el[2]


@_jit
def chol_solve(A, B, n, nrhs, L):
    """Solve A X = B in place of B (A (6, 6) SPD, first n rows; B (6, nrhs)); L is scratch."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    for c in range(nrhs):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * B[k, c]
            B[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = B[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * B[k, c]
            B[i, c] = s / L[i, i]


@_jit
def update_state(m, d, qpos, qvel, qfrc_bias, q, dq, bpos, bquat, blin, bang, qadr0, dof0):
    """kinematics.RobotState.update: the proprioception into the state data, then what the controller reads."""
    for i in range(3):
        qpos[i] = bpos[i]
        qvel[i] = blin[i]
        qvel[3 + i] = bang[i]
    for i in range(4):
        qpos[3 + i] = bquat[i]
    for j in range(29):
        qpos[qadr0 + j] = q[j]
        qvel[dof0 + j] = dq[j]
    mj_kinematics(m, d)
    mj_comPos(m, d)
    mj_crb(m, d)
    mj_comVel(m, d)
    mj_rne(m, d, 0, qfrc_bias.ctypes.data)
    mj_subtreeVel(m, d)


@_jit
def saturate_and_damp(tpos, clipped, head_lo, head_hi, reach_lo, reach_hi, max_reach, shoulders,
                      alpha, damper, prev_cmd, root_pos, root_mat, wrist_xpos, p):
    """controller._saturate and the target damper, in place on ``tpos`` (3, 3) (root frame).

    shoulders (2, 3): the reference's shoulder positions (root frame); root_mat (9,) the pelvis rotation,
    wrist_xpos (2, 3) the measured wrist sites (world); p (3,) scratch.
    """
    changed = False
    for i in range(3):
        h = clipf(tpos[0, i], head_lo[i], head_hi[i])
        changed = changed or h != tpos[0, i]
        tpos[0, i] = h
    clipped[0] = changed
    for k in range(2):
        nn = 0.0
        for i in range(3):
            p[i] = clipf(tpos[1 + k, i], reach_lo[i], reach_hi[i])
            v = p[i] - shoulders[k, i]
            nn += v * v
        n = math.sqrt(nn)
        if n > max_reach:
            for i in range(3):
                p[i] = shoulders[k, i] + (p[i] - shoulders[k, i]) * (max_reach / n)
        changed = False
        for i in range(3):
            changed = changed or abs(p[i] - tpos[1 + k, i]) > 1e-9
            tpos[1 + k, i] = p[i]
        clipped[1 + k] = changed
    for k in range(2):
        a = alpha[k]
        if a > 0:
            for i in range(3):
                x = 0.0
                for j in range(3):
                    x += root_mat[3 * j + i] * (wrist_xpos[k, j] - root_pos[j])
                damper[k, i] += tpos[1 + k, i] - prev_cmd[k, i]
                damper[k, i] = a * x + (1 - a) * damper[k, i]
                prev_cmd[k, i] = tpos[1 + k, i]
                tpos[1 + k, i] = damper[k, i]
        else:
            for i in range(3):
                damper[k, i] = tpos[1 + k, i]
                prev_cmd[k, i] = tpos[1 + k, i]


# ----------------------------------------------------------------------------- reference IK (kinematics.ReferenceIK)
@_jit
def _task(m, d, site_xpos, site_xmat, sid, p_des, Rd_ptr, col0, n, rot_w, pos_w, jp, jr, J, e, qd, qc, el, rv):
    """ReferenceIK._task: weighted (6, n) Jacobian of a site over joints col0.. and its pose error."""
    mj_jacSite(m, d, jp.ctypes.data, jr.ctypes.data, sid)
    for j in range(n):
        for i in range(3):
            J[i, j] = jp[i, col0 + j] * pos_w
            J[3 + i, j] = jr[i, col0 + j] * rot_w
    for i in range(3):
        e[i] = pos_w * (p_des[i] - site_xpos[sid, i])
    rot_error(Rd_ptr, site_xmat[sid], qd, qc, el, rv)
    for i in range(3):
        e[3 + i] = rot_w * rv[i]


@_jit
def _normal_matrix(J, n, reg, A):
    """A = J J^T + reg I (6, 6)."""
    for i in range(6):
        for k in range(6):
            s = 0.0
            for j in range(n):
                s += J[i, j] * J[k, j]
            A[i, k] = s + reg if i == k else s


@_jit
def ik_solve(m, d, qpos, site_xpos, site_xmat, q, q_nominal, lower, upper, qadr0, dof0, sites, tpos, trot,
             last_t, has_last, last_err, prm, jp, jr, J, e, A, B, L, dq, quat, rv, post, tmp, active, err):
    """ReferenceIK.solve in place on ``q`` (29) and the reference data; chains: head, wrists, feet.

    sites (5,): head, left/right wrist, left/right foot site ids; tpos (5, 3), trot (5, 3, 3) their targets
    (root frame); last_t (5, 12) / has_last (5,) / last_err (5,): the chains' memory between calls;
    prm: iterations, damping, head_pos_weight, wrist_rot_weight, posture_gain, max_step.
    """
    iterations = int(prm[0])
    lam2 = prm[1] ** 2
    for ch in range(5):
        active[ch] = True
        if has_last[ch]:
            dp = 0.0
            dr = 0.0
            for i in range(3):
                dp = _nanmax(dp, abs(tpos[ch, i] - last_t[ch, i]))
                for j in range(3):
                    dr = _nanmax(dr, abs(trot[ch, i, j] - last_t[ch, 3 + 3 * i + j]))
            still = dp < 1e-4 and dr < 1e-4
            active[ch] = not (still and last_err[ch] < 1e-6)
        if active[ch]:
            has_last[ch] = True
            for i in range(3):
                last_t[ch, i] = tpos[ch, i]
                for j in range(3):
                    last_t[ch, 3 + 3 * i + j] = trot[ch, i, j]
    qd, qc, el = quat[0], quat[1], quat[2, 0:3]
    for _it in range(iterations):
        for j in range(29):
            dq[j] = 0.0
        for ch in range(5):
            err[ch] = 0.0
            if not active[ch]:
                continue
            if ch == 0:
                col0, n, rot_w, pos_w = _WAIST0, 3, 1.0, prm[2]
            elif ch <= 2:
                col0, n, rot_w, pos_w = _ARM0[ch - 1], 7, prm[3], 1.0
            else:
                col0, n, rot_w, pos_w = _LEG0[ch - 3], 6, 1.0, 1.0
            _task(m, d, site_xpos, site_xmat, sites[ch], tpos[ch], _row(trot, ch), dof0 + col0, n, rot_w, pos_w,
                  jp, jr, J, e, qd, qc, el, rv)
            _normal_matrix(J, n, lam2, A)
            for i in range(6):
                B[i, 0] = e[i]
            if ch == 1 or ch == 2:  # step + null-space posture (elbow swivel) toward the nominal arm posture
                for i in range(6):
                    for j in range(n):
                        B[i, 1 + j] = J[i, j]
                chol_solve(A, B, 6, 1 + n, L)
                for j in range(n):
                    post[j] = prm[4] * (q_nominal[col0 + j] - q[col0 + j])
                for i in range(6):
                    s = 0.0
                    for j in range(n):
                        s += B[i, 1 + j] * post[j]
                    tmp[i] = s
                for j in range(n):
                    a = 0.0
                    b = 0.0
                    for i in range(6):
                        a += J[i, j] * B[i, 0]
                        b += J[i, j] * tmp[i]
                    dq[col0 + j] = a + post[j] - b
            else:
                chol_solve(A, B, 6, 1, L)
                for j in range(n):
                    a = 0.0
                    for i in range(6):
                        a += J[i, j] * B[i, 0]
                    dq[col0 + j] = a
            s = 0.0
            for i in range(6):
                s += e[i] * e[i]
            err[ch] = s
        for j in range(29):
            q[j] = clipf(q[j] + clipf(dq[j], -prm[5], prm[5]), lower[j], upper[j])
            qpos[qadr0 + j] = q[j]
        mj_kinematics(m, d)
        mj_comPos(m, d)
        anyact = False
        for ch in range(5):
            if active[ch]:
                last_err[ch] = err[ch]
            active[ch] = active[ch] and err[ch] > 1e-6  # |e| > 1 mm
            anyact = anyact or active[ch]
        if not anyact:
            break


@_jit
def _nanmax(a, b):
    """max that propagates NaN (as np.max over an array does)."""
    if a != a or b != b:
        return math.nan
    return b if b > a else a
