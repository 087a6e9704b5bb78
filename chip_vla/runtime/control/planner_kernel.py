"""Numba kernel of :meth:`LowerBodyPlanner.update` (compiled controller path).

The planner's state lives in one float vector while the compiled path runs (layout: :data:`STATE`);
:meth:`LowerBodyPlanner.load_vector` / :meth:`~LowerBodyPlanner.as_vector` move it to and from the
Python object, whose attributes stay what the loop and the experts read. Same operations as the
Python reference, in the same order.
"""

from __future__ import annotations

import math

from chip_vla.runtime.control.kernels import _jit

# offsets into the state vector
STATE = {"feet_w": 0, "feet_yaw": 6, "path_xy": 8, "path_yaw": 10, "height": 11, "com_int": 12, "swing": 14,
         "swing_t": 15, "swing_from": 16, "swing_from_yaw": 19, "next_swing": 20, "last_moving": 21, "settled": 22}
STATE_SIZE = 23
# parameter vector: PlannerConfig fields in this order, then the foot site height
PARAMS = ("min_height", "max_height", "max_speed", "max_yaw_rate", "height_rate", "step_time", "step_height",
          "stance_half_width", "com_kp", "com_ki", "com_offset_limit", "pelvis_x_offset", "move_threshold",
          "stand_height", "squat_pitch_gain", "foot_track_rate")


@_jit
def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@_jit
def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@_jit
def _nominal(k, x, y, yaw, hw, foot_h, out):
    side = 1.0 if k == 0 else -1.0
    c, s = math.cos(yaw), math.sin(yaw)
    out[0] = x + (c * 0.0 + -s * (side * hw) + 0.0 * 0.0)
    out[1] = y + (s * 0.0 + c * (side * hw) + 0.0 * 0.0)
    out[2] = foot_h


@_jit
def planner_update(S, P, foot_h, base, com, com_vel, root_pos, dt, feet_meas, foot_pos_r, foot_rot_r, out, w):
    """One planner step on state S; base (4,): vx, vy, yaw_rate, height; out: root_w (3), yaw, pitch, stepping.

    w (>= 12,) scratch.
    """
    ms, hw = P[2], P[7]
    vx = _clamp(base[0], -ms, ms)
    vy = _clamp(base[1], -ms, ms)
    wz = _clamp(base[2], -P[3], P[3])
    h_cmd = _clamp(base[3], P[0], P[1])
    S[11] += _clamp(h_cmd - S[11], -P[4] * dt, P[4] * dt)
    mt = P[12]
    moving = abs(vx) > mt or abs(vy) > mt or abs(wz) > 2.5 * mt
    if moving:
        c, s = math.cos(S[10]), math.sin(S[10])
        S[8] = S[8] + (c * vx + -s * vy) * dt
        S[9] = S[9] + (s * vx + c * vy) * dt
        S[10] = _wrap(S[10] + wz * dt)
        S[22] = 0.0
    if S[14] < 0 and S[22] == 0.0:
        far = 0.0
        yaw_far = 0.0
        for k in range(2):
            _nominal(k, S[8], S[9], S[10], hw, foot_h, w)
            dx = S[3 * k] - w[0]
            dy = S[3 * k + 1] - w[1]
            n = math.sqrt(dx * dx + dy * dy)
            a = abs(_wrap(S[6 + k] - S[10]))
            if k == 0:
                far, yaw_far = n, a
            else:  # Python's max(first, second): the second only when strictly larger
                far = n if n > far else far
                yaw_far = a if a > yaw_far else yaw_far
        settled = not (moving or far > 0.03 or yaw_far > 0.08)
        S[22] = 1.0 if settled else 0.0
        if not settled:
            sw = int(S[20])
            S[14] = S[20]
            S[15] = 0.0
            for i in range(3):
                S[16 + i] = S[3 * sw + i]
            S[19] = S[6 + sw]
    if S[14] >= 0:
        k = int(S[14])
        st = P[5]
        S[15] += dt
        s = min(S[15] / st, 1.0)
        c, sn = math.cos(S[10]), math.sin(S[10])
        ax = S[8] + (c * vx + -sn * vy) * 0.5 * st
        ay = S[9] + (sn * vx + c * vy) * 0.5 * st
        ahead_yaw = _wrap(S[10] + wz * 0.5 * st)
        _nominal(k, ax, ay, ahead_yaw, hw, foot_h, w)
        blend = 0.5 - 0.5 * math.cos(math.pi * s)
        for i in range(2):
            S[3 * k + i] = (1 - blend) * S[16 + i] + blend * w[i]
        S[3 * k + 2] = foot_h + P[6] * math.sin(math.pi * s)
        S[6 + k] = _wrap(S[19] + blend * _wrap(ahead_yaw - S[19]))
        if s >= 1.0:
            S[3 * k + 2] = foot_h
            S[14] = -1.0
            S[20] = 1.0 - k
    S[21] = 1.0 if moving else 0.0
    if S[14] < 0 and not moving:
        lim = P[15] * dt
        sx = 0.0
        sy = 0.0
        for k in range(2):
            ex = _clamp(feet_meas[k, 0] - S[3 * k], -lim, lim)
            ey = _clamp(feet_meas[k, 1] - S[3 * k + 1], -lim, lim)
            S[3 * k] += ex
            S[3 * k + 1] += ey
            sx += ex
            sy += ey
        S[8] = S[8] + sx / 2.0
        S[9] = S[9] + sy / 2.0
    # desired pelvis: CoM over the feet centre (PI on the measured CoM error)
    cx = (S[0] + S[3]) / 2.0
    cy = (S[1] + S[4]) / 2.0
    yaw = _wrap(math.atan2(math.sin(S[6]) + math.sin(S[7]), math.cos(S[6]) + math.cos(S[7])))
    c, s = math.cos(yaw), math.sin(yaw)
    tx = cx + (c * P[11] + -s * 0.0)
    ty = cy + (s * P[11] + c * 0.0)
    if S[14] >= 0:
        j = 1 - int(S[14])
        tx, ty = S[3 * j], S[3 * j + 1]
    omega0 = math.sqrt(9.81 / max(S[11], 0.3))
    ex = tx - (com[0] + com_vel[0] / omega0)
    ey = ty - (com[1] + com_vel[1] / omega0)
    lo = P[10]
    S[12] = _clamp(S[12] + P[9] * ex * dt, -lo, lo)
    S[13] = _clamp(S[13] + P[9] * ey * dt, -lo, lo)
    rx = tx - (com[0] - root_pos[0]) + _clamp(P[8] * ex, -0.05, 0.05) + S[12]
    ry = ty - (com[1] - root_pos[1]) + _clamp(P[8] * ey, -0.05, 0.05) + S[13]
    pitch = _clamp(P[14] * (P[13] - S[11]), 0.0, 0.6)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # R_root_w = yaw_matrix(yaw) @ pitch matrix, stored row-major in w[0:9]
    w[0], w[1], w[2] = c * cp + -s * 0.0 + 0.0 * -sp, c * 0.0 + -s * 1.0 + 0.0 * 0.0, c * sp + -s * 0.0 + 0.0 * cp
    w[3], w[4], w[5] = s * cp + c * 0.0 + 0.0 * -sp, s * 0.0 + c * 1.0 + 0.0 * 0.0, s * sp + c * 0.0 + 0.0 * cp
    w[6], w[7], w[8] = 0.0 * cp + 0.0 * 0.0 + 1.0 * -sp, 0.0 * 0.0 + 0.0 * 1.0 + 1.0 * 0.0, \
        0.0 * sp + 0.0 * 0.0 + 1.0 * cp
    root = (rx, ry, S[11])
    for k in range(2):
        for i in range(3):
            foot_pos_r[k, i] = w[i] * (S[3 * k] - root[0]) + w[3 + i] * (S[3 * k + 1] - root[1]) + \
                w[6 + i] * (S[3 * k + 2] - root[2])
        cy_, sy_ = math.cos(S[6 + k]), math.sin(S[6 + k])
        for i in range(3):  # R_root_w^T @ yaw_matrix(feet_yaw[k])
            foot_rot_r[k, i, 0] = w[i] * cy_ + w[3 + i] * sy_ + w[6 + i] * 0.0
            foot_rot_r[k, i, 1] = w[i] * -sy_ + w[3 + i] * cy_ + w[6 + i] * 0.0
            foot_rot_r[k, i, 2] = w[i] * 0.0 + w[3 + i] * 0.0 + w[6 + i] * 1.0
    out[0], out[1], out[2], out[3], out[4] = rx, ry, S[11], yaw, pitch
    out[5] = 1.0 if S[14] >= 0 else 0.0
