"""A two-robot compliant grasp planner after SpringGrasp: where the two G1s stand, where their four wrists
touch the object, and whether the compliant squeeze can hold it.

Decision variables (``scipy.optimize.minimize``, SLSQP): per robot the stance (distance of the pelvis from
the object centre along the object's x axis, lateral offset), per hand the contact point on the object's
surface (2 surface parameters, :meth:`CollabObject.surface`). The wrist *target* is the contact point pushed
``penetration`` into the object, so the compliance law gives each hand a squeeze force

    f = min(k (penetration + hand_radius), max_force),  k = 1 / (1/k)  (1/k = 0: the controller's k_max)

along the inward normal (the hand surface stops ``hand_radius`` outside the wrist site). Gravity and the
four normal forces must be balanced by tangential friction forces ``t_j`` (minimum-norm solution of the
6 force/torque equations); each must stay inside the friction cone ``|t_j| <= mu f_j / safety``. Further
constraints: every wrist target (grasp and lifted) within the arm's reach from its shoulder, the knees and
the pelvis front a margin away from the object, the two hands of a robot apart. The objective minimises
the cone usage and the hands' distance from a comfortable reach.

The **friction budget** is the largest object mass the planned contacts hold inside the cone at the
commanded 1/k; an object whose mass exceeds it (or that no stance brings within reach) raises
:class:`UngraspableError` naming the limit, before any simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from chip_vla.rotations import yaw_matrix
from chip_vla.tasks.collab.objects import CollabObject
from chip_vla.tasks.errors import TaskError

G = 9.81


class UngraspableError(TaskError, ValueError):
    """The planner cannot grasp the object: out of reach, in collision, or too heavy for the friction cone."""


@dataclass(frozen=True)
class RobotGeometry:
    """Standing G1 points in its root (pelvis) frame [m] (measured on the model at the keyframe)."""

    pelvis_height: float = 0.76
    shoulders: tuple[tuple[float, float, float], ...] = ((0.0, 0.10, 0.29), (0.0, -0.10, 0.29))
    max_reach: float = 0.52  # the controller's reach sphere radius [m]
    reach_margin: float = 0.05  # plan this far inside it [m]
    comfort_reach: float = 0.40  # preferred shoulder-wrist distance [m]
    knees: tuple[tuple[float, float, float], ...] = ((0.13, 0.12, -0.42), (0.13, -0.12, -0.42))
    body_front: tuple[tuple[float, float, float], ...] = ((0.12, 0.0, 0.0), (0.12, 0.0, 0.25))  # pelvis, chest
    head: tuple[float, float, float] = (0.0, 0.0, 0.394)  # head 3-point site
    hand_radius: float = 0.035  # wrist site to hand surface [m]


@dataclass(frozen=True)
class GraspConfig:
    """What the planner asks of a grasp."""

    compliance: float = 0.04  # commanded 1/k of all four hands [m/N]; 0 = the stiffest mode
    k_max: float = 4000.0  # stiffness at 1/k = 0 [N/m] (controller ImpedanceConfig.k_max)
    max_force: float = 40.0  # spring force bound per hand [N] (controller ImpedanceConfig.max_force)
    penetration: float = 0.10  # wrist targets this far inside the surface [m]
    friction: float = 1.5  # contact friction coefficient (MuJoCo: the larger of hand 1.5 / object)
    safety: float = 1.5  # cone usage at most 1/safety
    knee_margin: float = 0.10  # knees / pelvis front at least this far from the object [m]
    hand_gap: float = 0.16  # the two hands of one robot at least this far apart [m]
    lift: float = 0.15  # the lifted targets (this much higher) must be in reach too [m]
    pregrasp: float = 0.12  # pre-grasp targets this far outside the contact point along the normal [m]

    @property
    def stiffness(self) -> float:
        return self.k_max if self.compliance <= 1.0 / self.k_max else 1.0 / self.compliance

    def squeeze_force(self, hand_radius: float) -> float:
        return float(min(self.stiffness * (self.penetration + hand_radius), self.max_force))


@dataclass(frozen=True)
class RobotGrasp:
    """One robot's part of the plan (world frame)."""

    pelvis_xy: np.ndarray  # (2,) stance
    yaw: float  # heading [rad]
    head_pos: np.ndarray  # (3,) head target
    contacts: np.ndarray  # (2, 3) left / right contact points on the surface
    normals: np.ndarray  # (2, 3) outward surface normals there
    grasp: np.ndarray  # (2, 3) wrist targets inside the object
    pregrasp: np.ndarray  # (2, 3) wrist targets outside it


@dataclass(frozen=True)
class GraspPlan:
    robots: tuple[RobotGrasp, RobotGrasp]
    squeeze_force: float  # per hand [N]
    friction_forces: np.ndarray  # (4, 3) minimum-norm tangential forces [N]
    cone_usage: np.ndarray  # (4,) |t| / (mu f)
    budget_kg: float  # friction budget: the largest mass these contacts hold at the commanded 1/k [kg]
    residual_n: float  # force/torque balance residual of the friction solution [N]
    knee_clearance: float  # smallest knee / body-front distance to the object [m]
    reach_slack: float  # smallest (max_reach - margin - shoulder distance) over all wrist targets [m]

    def summary(self) -> dict:
        return {"squeeze_force_n": round(self.squeeze_force, 3), "budget_kg": round(self.budget_kg, 3),
                "cone_usage": np.round(self.cone_usage, 3).tolist(), "residual_n": round(self.residual_n, 6),
                "knee_clearance_m": round(self.knee_clearance, 3), "reach_slack_m": round(self.reach_slack, 3)}


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    return np.column_stack([t1, np.cross(n, t1)])


def friction_solution(obj: CollabObject, points: np.ndarray, normals: np.ndarray, f: float,
                      mass: float) -> tuple[np.ndarray, float]:
    """Minimum-norm tangential forces (4, 3) balancing gravity and the inward squeeze ``f`` at each contact,
    and the force/torque residual [N] (0 when the tangential forces can balance it)."""
    com = np.asarray(obj.pos, float)
    A = np.zeros((6, 2 * len(points)))
    b = np.zeros(6)
    b[2] = mass * G
    for j, (p, n) in enumerate(zip(points, normals, strict=True)):
        T = _tangent_basis(n)
        r = p - com
        A[0:3, 2 * j:2 * j + 2] = T
        A[3:6, 2 * j:2 * j + 2] = np.cross(r[:, None].T, T.T).T
        F = -f * n  # squeeze: inward
        b[0:3] -= F
        b[3:6] -= np.cross(r, F)
    a, *_ = np.linalg.lstsq(A, b, rcond=None)
    t = np.stack([_tangent_basis(n) @ a[2 * j:2 * j + 2] for j, n in enumerate(normals)])
    return t, float(np.linalg.norm(A @ a - b))


def friction_budget(obj: CollabObject, points: np.ndarray, normals: np.ndarray, f: float, mu: float) -> float:
    """The largest mass [kg] whose minimum-norm friction forces stay inside the cone |t| <= mu f."""
    lo, hi = 0.0, 200.0
    for _ in range(50):
        m = 0.5 * (lo + hi)
        t, res = friction_solution(obj, points, normals, f, m)
        ok = res < 1e-6 and bool(np.all(np.linalg.norm(t, axis=1) <= mu * f))
        lo, hi = (m, hi) if ok else (lo, m)
    return lo


class _Problem:
    """The optimisation: x = [d0, e0, d1, e1, u0l, v0l, u0r, v0r, u1l, v1l, u1r, v1r]."""

    def __init__(self, obj: CollabObject, cfg: GraspConfig, geo: RobotGeometry):
        self.obj, self.cfg, self.geo = obj, cfg, geo
        self.f = cfg.squeeze_force(geo.hand_radius)
        self.Ro = yaw_matrix(obj.yaw)

    def robot_pose(self, x: np.ndarray, i: int) -> tuple[np.ndarray, float]:
        sgn = -1.0 if i == 0 else 1.0
        d, e = x[2 * i], x[2 * i + 1]
        xy = np.asarray(self.obj.pos[:2]) + (self.Ro @ np.array([sgn * d, e, 0.0]))[:2]
        return xy, self.obj.yaw + (0.0 if i == 0 else np.pi)

    def contacts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts, nrm = [], []
        for i in range(2):
            for h in range(2):
                u, v = x[4 + 4 * i + 2 * h: 6 + 4 * i + 2 * h]
                p, n = self.obj.surface(i, u, v)
                pts.append(p)
                nrm.append(n)
        return np.array(pts), np.array(nrm)

    def _world(self, xy: np.ndarray, yaw: float, p_r) -> np.ndarray:
        return np.array([xy[0], xy[1], self.geo.pelvis_height]) + yaw_matrix(yaw) @ np.asarray(p_r, float)

    def reach_slack(self, x: np.ndarray) -> np.ndarray:
        pts, nrm = self.contacts(x)
        out = []
        for i in range(2):
            xy, yaw = self.robot_pose(x, i)
            for h in range(2):
                sh = self._world(xy, yaw, self.geo.shoulders[h])
                tgt = pts[2 * i + h] - self.cfg.penetration * nrm[2 * i + h]
                for dz in (0.0, self.cfg.lift):
                    out.append(self.geo.max_reach - self.geo.reach_margin - np.linalg.norm(tgt + [0, 0, dz] - sh))
        return np.array(out)

    def clearance(self, x: np.ndarray) -> np.ndarray:
        out = []
        for i in range(2):
            xy, yaw = self.robot_pose(x, i)
            for p in (*self.geo.knees, *self.geo.body_front):
                out.append(self.obj.signed_distance(self._world(xy, yaw, p)) - self.cfg.knee_margin)
        return np.array(out)

    def hand_order(self, x: np.ndarray) -> np.ndarray:
        """Each robot's left hand on its left, the hands ``hand_gap`` apart (robot frame lateral axis)."""
        pts, _ = self.contacts(x)
        out = []
        for i in range(2):
            _, yaw = self.robot_pose(x, i)
            left = yaw_matrix(yaw)[:, 1]
            out.append(float((pts[2 * i] - pts[2 * i + 1]) @ left) - self.cfg.hand_gap)
        return np.array(out)

    def cone(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        pts, nrm = self.contacts(x)
        t, res = friction_solution(self.obj, pts, nrm, self.f, self.obj.mass)
        return np.linalg.norm(t, axis=1) / (self.cfg.friction * self.f), res

    def objective(self, x: np.ndarray) -> float:
        usage, res = self.cone(x)
        pts, nrm = self.contacts(x)
        comfort = 0.0
        for i in range(2):
            xy, yaw = self.robot_pose(x, i)
            for h in range(2):
                sh = self._world(xy, yaw, self.geo.shoulders[h])
                tgt = pts[2 * i + h] - self.cfg.penetration * nrm[2 * i + h]
                comfort += (np.linalg.norm(tgt - sh) - self.geo.comfort_reach) ** 2
        return float(np.sum(usage ** 2) + 10.0 * comfort + res ** 2 + 0.01 * np.sum(x[1:4:2] ** 2))

    def bounds(self) -> list[tuple[float, float]]:
        o = self.obj
        reach = self.geo.max_reach + 0.2
        d_lo = o.half[0] if o.shape == "box" else o.half[0]
        stance = [(d_lo, d_lo + reach), (-0.15, 0.15)] * 2
        if o.shape == "box":
            uv = [(-0.95, 0.95), (-0.9, 0.9)] * 4
        else:
            uv = [(-1.2, 1.2), (-0.8, 0.8)] * 4
        return stance + uv

    def x0(self) -> np.ndarray:
        o = self.obj
        d = o.half[0] + 0.25
        u = 0.6 if o.shape == "box" else 0.6
        return np.array([d, 0.0, d, 0.0, u, 0.0, -u, 0.0, u, 0.0, -u, 0.0])


def plan_grasp(obj: CollabObject, cfg: GraspConfig | None = None, geo: RobotGeometry | None = None) -> GraspPlan:
    """Plan the two-robot grasp of ``obj`` (at its pose); raise :class:`UngraspableError` naming the limit."""
    cfg = cfg or GraspConfig()
    geo = geo or RobotGeometry()
    pb = _Problem(obj, cfg, geo)
    cons = [{"type": "ineq", "fun": pb.reach_slack}, {"type": "ineq", "fun": pb.clearance},
            {"type": "ineq", "fun": pb.hand_order}]  # the cone is in the objective, checked after
    res = minimize(pb.objective, pb.x0(), method="SLSQP", bounds=pb.bounds(), constraints=cons,
                   options={"maxiter": 300, "ftol": 1e-9})
    x = res.x
    reach, clear, order = pb.reach_slack(x), pb.clearance(x), pb.hand_order(x)
    usage, resid = pb.cone(x)
    pts, nrm = pb.contacts(x)
    budget = friction_budget(obj, pts, nrm, pb.f, cfg.friction)
    tag = f"{obj.name} at 1/k {cfg.compliance:g} m/N"
    if reach.min() < -1e-3:
        raise UngraspableError(f"{tag}: a wrist target is {-reach.min() + geo.reach_margin:.3f} m beyond the "
                               f"{geo.max_reach - geo.reach_margin:.2f} m reach from its shoulder at every stance the "
                               f"knee clearance allows (object too large or too high); use a smaller / lower object")
    if clear.min() < -1e-3:
        raise UngraspableError(f"{tag}: a knee / the pelvis comes {clear.min() + cfg.knee_margin:.3f} m from the "
                               f"object (< knee_margin {cfg.knee_margin} m) at every stance in reach")
    if order.min() < -1e-3:
        raise UngraspableError(f"{tag}: the two hands of a robot cannot be {cfg.hand_gap} m apart on the object")
    if budget < obj.mass * cfg.safety - 1e-6:
        raise UngraspableError(f"{tag}: mass {obj.mass:g} kg exceeds the friction budget {budget:.3f} kg / safety "
                               f"{cfg.safety:g} (4 hands x {pb.f:.2f} N squeeze, mu {cfg.friction:g}); use a stiffer "
                               f"1/k (<= {_needed_compliance(obj, cfg, geo, pts, nrm):.4f} m/N) or a lighter object")
    t, _ = friction_solution(obj, pts, nrm, pb.f, obj.mass)
    robots = []
    for i in range(2):
        xy, yaw = pb.robot_pose(x, i)
        c, n = pts[2 * i:2 * i + 2], nrm[2 * i:2 * i + 2]
        robots.append(RobotGrasp(pelvis_xy=xy, yaw=float(yaw), head_pos=pb._world(xy, yaw, geo.head), contacts=c,
                                 normals=n, grasp=c - cfg.penetration * n, pregrasp=c + cfg.pregrasp * n))
    return GraspPlan(robots=(robots[0], robots[1]), squeeze_force=pb.f, friction_forces=t, cone_usage=usage,
                     budget_kg=budget, residual_n=resid, knee_clearance=float(clear.min() + cfg.knee_margin),
                     reach_slack=float(reach.min()))


def _needed_compliance(obj: CollabObject, cfg: GraspConfig, geo: RobotGeometry, pts: np.ndarray,
                       nrm: np.ndarray) -> float:
    """The largest 1/k whose squeeze holds ``obj`` with the safety factor at these contacts (0: none does)."""
    per_newton = friction_budget(obj, pts, nrm, 1.0, cfg.friction)  # budget is linear in f for box faces
    f_needed = obj.mass * cfg.safety / max(per_newton, 1e-9)
    if f_needed > cfg.max_force:
        return 0.0
    return (cfg.penetration + geo.hand_radius) / f_needed
