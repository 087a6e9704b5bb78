"""The scripted collaborative grasp: per robot a timeline of world-frame 3-point keyframes from the plan.

Phases (the paper's three, then transport and place): **walk** (the whole 3-point target moved rigidly from
where the robot starts to its planned stance), **approach** (wrists to the pre-grasp points outside the
object, palms turned to the surface normals), **touch** (to the contact points), **grasp** (``penetration``
inside the object: the compliant squeeze), **lift** (head and wrists up), **hold** (the success window), and
with transport: **transport** (every target translated together), **place** (down onto the destination
pedestal), **release** (wrists back out). Keyframes are joined by straight lines (zero curvature) timed
with a minimum-jerk profile; :meth:`Timeline.at` also serves the controller's preview.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from chip_vla.rotations import axis_angle_to_matrix, matrix_to_axis_angle, yaw_matrix
from chip_vla.runtime.control.global_tracking import GlobalTargets
from chip_vla.tasks.collab.planner import RobotGrasp
from chip_vla.tasks.expert_base import min_jerk


@dataclass(frozen=True)
class ScriptConfig:
    """Timing [s] and offsets [m] of the scripted grasp."""

    settle_s: float = 0.5
    raise_s: float = 1.5  # wrists up to their ready points before walking
    ready_m: float = 0.0  # ready points this far beyond the pre-grasp points along the normals [m]
    palms_to_normals: bool = False  # turn the palm axis to the surface normal (else keep the hold orientation)
    walk_speed: float = 0.25  # average speed of the walk phase [m/s] (its duration follows from the distance)
    approach_s: float = 2.0
    touch_s: float = 1.0
    grasp_s: float = 1.0
    squeeze_s: float = 1.0  # wait with the squeeze on before lifting
    lift_s: float = 4.0
    lift_m: float = 0.18  # wrist targets up by this much [m]
    head_lift_m: float = 0.0  # head target up by this much (pelvis height +3 cm) [m]
    crouch_m: float = 0.03  # head target this much lower while grasping [m]
    hold_s: float = 5.0  # the success window [s]
    transport_m: float = 0.0  # carry the object this far along world +y after the hold (0: no transport) [m]
    transport_speed: float = 0.15  # [m/s]
    place_s: float = 2.5
    release_s: float = 1.5
    release_m: float = 0.12  # wrists back out along the normals on release [m]
    # 1/k of the hands until the touch ends (settle .. touch: free space) [m/N]; None: the trial's compliance
    reach_compliance: float | None = None


@dataclass(frozen=True)
class Keyframe:
    t: float
    phase: str
    targets: GlobalTargets
    compliance: float


def _lerp_rot(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    return R0 @ axis_angle_to_matrix(s * matrix_to_axis_angle(R0.T @ R1))


def _interp(a: GlobalTargets, b: GlobalTargets, s: float) -> GlobalTargets:
    wr = None
    if a.wrist_rot is not None and b.wrist_rot is not None:
        wr = np.stack([_lerp_rot(a.wrist_rot[k], b.wrist_rot[k], s) for k in range(2)])
    return GlobalTargets(head_pos=(1 - s) * a.head_pos + s * b.head_pos, head_rot=_lerp_rot(a.head_rot, b.head_rot, s),
                         wrist_pos=(1 - s) * a.wrist_pos + s * b.wrist_pos, wrist_rot=wr)


class Timeline:
    """Keyframes of one robot; ``at(t)`` interpolates (minimum jerk between consecutive keyframes)."""

    def __init__(self, keys: list[Keyframe]):
        self.keys = keys

    @property
    def end(self) -> float:
        return self.keys[-1].t

    def phase_times(self) -> dict[str, float]:
        """When each phase ends [s]."""
        return {k.phase: k.t for k in self.keys}

    def at(self, t: float) -> tuple[GlobalTargets, str, float]:
        ks = self.keys
        if t <= ks[0].t:
            return ks[0].targets, ks[0].phase, ks[0].compliance
        for a, b in zip(ks, ks[1:], strict=False):
            if t <= b.t:
                s = min_jerk((t - a.t) / max(b.t - a.t, 1e-9))
                return _interp(a.targets, b.targets, s), b.phase, b.compliance
        return ks[-1].targets, "done", ks[-1].compliance


def palm_rotation(normal_w: np.ndarray, default_w: np.ndarray, palm_axis: np.ndarray) -> np.ndarray:
    """Wrist orientation (world) closest to ``default_w`` whose hand-frame ``palm_axis`` is along ``normal_w``.

    The unidirectional compliance acts along that axis, so the squeeze is compliant and the weight is not.
    """
    a_w = default_w @ palm_axis
    best, best_angle = default_w, np.inf
    for sgn in (1.0, -1.0):
        n = sgn * normal_w / np.linalg.norm(normal_w)
        axis = np.cross(a_w, n)
        s, c = np.linalg.norm(axis), float(a_w @ n)
        ang = float(np.arctan2(s, c))
        R = default_w if s < 1e-9 else axis_angle_to_matrix(axis / s * ang) @ default_w
        if ang < best_angle:
            best, best_angle = R, ang
    return best


def robot_timeline(start: GlobalTargets, start_pelvis: tuple[np.ndarray, float], plan: RobotGrasp,
                   compliance: float, cfg: ScriptConfig, palm_axis: np.ndarray,
                   place_drop_m: float = 0.0) -> Timeline:
    """The keyframes of one robot from its start targets (hold pose) to the end of the script."""
    p0, yaw0 = start_pelvis
    # walk: the start targets moved rigidly with the pelvis from the start to the planned stance
    dyaw = plan.yaw - yaw0
    Rd = yaw_matrix(dyaw)
    pel1 = np.array([*plan.pelvis_xy, p0[2]])

    def carry(p: np.ndarray) -> np.ndarray:
        return pel1 + (np.asarray(p) - p0) @ Rd.T

    def uncarry(p: np.ndarray) -> np.ndarray:
        return p0 + (np.asarray(p) - pel1) @ Rd

    # level wrists, hand x (the fingers) along the robot's forward: the squeeze axis (trial.PUSH_AXIS)
    default_rot = start.wrist_rot if start.wrist_rot is not None else np.tile(yaw_matrix(yaw0), (2, 1, 1))
    # raise: the wrists to their ready points (further out than the pre-grasp, at grasp height) before walking
    ready_w = plan.pregrasp + cfg.ready_m * plan.normals
    raised = GlobalTargets(start.head_pos.copy(), start.head_rot.copy(), np.stack([uncarry(p) for p in ready_w]),
                           default_rot)
    walk = GlobalTargets(carry(raised.head_pos), Rd @ raised.head_rot, ready_w.copy(),
                         np.einsum("ij,kjl->kil", Rd, default_rot))
    default_rot = walk.wrist_rot
    palms = np.stack([palm_rotation(plan.normals[k], default_rot[k], palm_axis) if cfg.palms_to_normals
                      else default_rot[k] for k in range(2)])
    head_rot = yaw_matrix(plan.yaw)
    crouch = plan.head_pos - [0.0, 0.0, cfg.crouch_m]
    pre = GlobalTargets(crouch, head_rot, plan.pregrasp.copy(), palms)
    touch = replace(pre, wrist_pos=plan.contacts.copy())
    grasp = replace(pre, wrist_pos=plan.grasp.copy())
    up = np.array([0.0, 0.0, cfg.lift_m])
    lifted = GlobalTargets(plan.head_pos + [0.0, 0.0, cfg.head_lift_m], head_rot, plan.grasp + up, palms)
    walk_dist = float(np.linalg.norm(pel1[:2] - p0[:2]))
    start = replace(start, wrist_rot=raised.wrist_rot)
    rc = compliance if cfg.reach_compliance is None else cfg.reach_compliance
    keys = [Keyframe(0.0, "settle", start, rc), Keyframe(cfg.settle_s, "settle", start, rc)]
    t = cfg.settle_s + cfg.raise_s
    keys.append(Keyframe(t, "walk", raised, rc))
    if walk_dist > 0.02 or abs(dyaw) > 0.02:
        t += max(1.0, walk_dist / cfg.walk_speed)
        keys.append(Keyframe(t, "walk", walk, rc))
        t += 1.0
        keys.append(Keyframe(t, "walk", walk, rc))
    for dt, phase, tg in ((cfg.approach_s, "approach", pre), (cfg.touch_s, "touch", touch),
                          (cfg.grasp_s, "grasp", grasp), (cfg.squeeze_s, "grasp", grasp),
                          (cfg.lift_s, "lift", lifted), (cfg.hold_s, "hold", lifted)):
        t += dt
        keys.append(Keyframe(t, phase, tg, rc if phase in ("approach", "touch") else compliance))
    if cfg.transport_m > 0:
        shift = np.array([0.0, cfg.transport_m, 0.0])
        moved = replace(lifted, head_pos=lifted.head_pos + shift, wrist_pos=lifted.wrist_pos + shift)
        t += max(2.0, cfg.transport_m / cfg.transport_speed)
        keys.append(Keyframe(t, "transport", moved, compliance))
        t += 1.0
        keys.append(Keyframe(t, "transport", moved, compliance))
        down = np.array([0.0, 0.0, cfg.lift_m + place_drop_m])
        placed = replace(moved, head_pos=plan.head_pos + shift, wrist_pos=moved.wrist_pos - down)
        t += cfg.place_s
        keys.append(Keyframe(t, "place", placed, compliance))
        out = placed.wrist_pos + cfg.release_m * plan.normals
        t += cfg.release_s
        keys.append(Keyframe(t, "release", replace(placed, wrist_pos=out), compliance))
        t += 1.5
        keys.append(Keyframe(t, "release", replace(placed, wrist_pos=out), compliance))
    return Timeline(keys)
