"""The two-robot grasp planner on hand-made objects: force balance, friction cone, no collision, reach; and
an ungraspable object is one clear error before any simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chip_vla.tasks.collab.objects import CollabObject, get_object
from chip_vla.tasks.collab.planner import (
    GraspConfig,
    RobotGeometry,
    UngraspableError,
    friction_budget,
    friction_solution,
    plan_grasp,
)

BOX = CollabObject("hand_box", "box", (0.25, 0.20, 0.10), 0.5, centre_height=0.88).with_pose((0.1, -0.2), 0.3)
BALL = CollabObject("hand_ball", "sphere", (0.2, 0.2, 0.2), 0.4, centre_height=0.88).with_pose((0.0, 0.0), 0.0)


def _check_plan(obj: CollabObject, cfg: GraspConfig) -> None:
    geo = RobotGeometry()
    plan = plan_grasp(obj, cfg, geo)
    pts = np.concatenate([r.contacts for r in plan.robots])
    nrm = np.concatenate([r.normals for r in plan.robots])
    # contacts on the surface, targets inside it by the penetration
    for p in pts:
        assert abs(obj.signed_distance(p)) < 1e-6
    for r in plan.robots:
        for g, c, n in zip(r.grasp, r.contacts, r.normals, strict=True):
            assert np.allclose(g, c - cfg.penetration * n) and obj.signed_distance(g) < 0
    # force and torque balance: squeeze + friction + gravity = 0
    f = plan.squeeze_force
    total = (-f * nrm + plan.friction_forces).sum(0) + np.array([0, 0, -obj.mass * 9.81])
    com = np.asarray(obj.pos)
    torque = sum(np.cross(p - com, -f * n + t) for p, n, t in zip(pts, nrm, plan.friction_forces, strict=True))
    assert np.abs(total).max() < 1e-6 and np.abs(torque).max() < 1e-6
    # friction tangential and inside the cone with the safety factor
    assert np.abs(np.sum(plan.friction_forces * nrm, axis=1)).max() < 1e-9
    assert np.all(np.linalg.norm(plan.friction_forces, axis=1) <= cfg.friction * f / cfg.safety + 1e-6)
    # no collision: knees and pelvis front clear of the object; wrists within reach of their shoulders
    for r in plan.robots:
        Rz = np.array([[np.cos(r.yaw), -np.sin(r.yaw), 0], [np.sin(r.yaw), np.cos(r.yaw), 0], [0, 0, 1]])
        base = np.array([*r.pelvis_xy, geo.pelvis_height])
        for k in (*geo.knees, *geo.body_front):
            assert obj.signed_distance(base + Rz @ np.array(k)) >= cfg.knee_margin - 1e-4
        for h in range(2):
            sh = base + Rz @ np.array(geo.shoulders[h])
            assert np.linalg.norm(r.grasp[h] - sh) <= geo.max_reach - geo.reach_margin + 1e-4
            assert np.linalg.norm(r.grasp[h] + [0, 0, cfg.lift] - sh) <= geo.max_reach - geo.reach_margin + 1e-4
        # the robots face the object
        fwd = Rz[:, 0]
        assert float(fwd @ (np.asarray(obj.pos) - base)) > 0
    assert plan.budget_kg >= obj.mass * cfg.safety


@pytest.mark.parametrize("obj", [BOX, BALL], ids=["box", "ball"])
@pytest.mark.parametrize("compliance", [0.04, 0.0])
def test_plan_satisfies_constraints(obj, compliance):
    _check_plan(obj, GraspConfig(compliance=compliance))


def test_squeeze_force_is_the_compliance_law():
    geo = RobotGeometry()
    cfg = GraspConfig(compliance=0.04, penetration=0.05)
    assert cfg.squeeze_force(geo.hand_radius) == pytest.approx((0.05 + geo.hand_radius) / 0.04)
    assert GraspConfig(compliance=0.0).squeeze_force(geo.hand_radius) == GraspConfig().max_force  # bounded stiff


def test_friction_budget_of_a_box_by_hand():
    """Four horizontal squeezes f on two opposite faces hold m = 4 mu f / g (each hand carries m g / 4)."""
    obj = BOX.with_pose((0.0, 0.0), 0.0)
    pts = np.array([[-0.25, 0.1, 0.88], [-0.25, -0.1, 0.88], [0.25, 0.1, 0.88], [0.25, -0.1, 0.88]])
    nrm = np.array([[-1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    assert friction_budget(obj, pts, nrm, 2.0, 1.5) == pytest.approx(4 * 1.5 * 2.0 / 9.81, rel=1e-6)
    t, res = friction_solution(obj, pts, nrm, 2.0, 1.0)
    assert res < 1e-9 and np.allclose(t, [[0, 0, 9.81 / 4]] * 4)


def test_too_heavy_is_one_error_naming_the_budget():
    heavy = dataclasses.replace(get_object("box35"), mass=5.0).with_pose((0.0, 0.0), 0.0)
    with pytest.raises(UngraspableError, match=r"friction budget .* kg .* 1/k \(<= "):
        plan_grasp(heavy, GraspConfig(compliance=0.04))


def test_out_of_reach_is_one_error_naming_the_reach():
    big = CollabObject("tall", "box", (0.3, 0.3, 0.6), 0.2, centre_height=2.0).with_pose((0.0, 0.0), 0.0)
    with pytest.raises(UngraspableError, match="reach"):
        plan_grasp(big, GraspConfig(compliance=0.04))
