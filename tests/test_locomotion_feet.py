"""Lower-body planner: standing feet follow the measured feet (rate-limited), the path stays between them."""

from __future__ import annotations

import numpy as np

from chip_vla.runtime.control.locomotion import LowerBodyPlanner, PlannerConfig
from chip_vla.runtime.control.types import BaseCommand

DT = 0.01


def _standing_planner() -> LowerBodyPlanner:
    p = LowerBodyPlanner(PlannerConfig(), foot_site_height=0.0)
    p.reset(np.array([[0.0, 0.118, 0.0], [0.0, -0.118, 0.0]]), 0.0, 0.74)
    return p


def _update(p: LowerBodyPlanner, feet_meas: np.ndarray | None, n: int = 1) -> None:
    com = np.array([0.0, 0.0, 0.7])
    for _ in range(n):
        p.update(BaseCommand(height=0.74), com, np.zeros(3), np.array([0.0, 0.0, 0.74]), DT, feet_meas)


def test_standing_feet_follow_the_measured_feet_at_the_rate_limit():
    p = _standing_planner()
    _update(p, None, 5)  # settle (the feet are on their nominal spots)
    meas = p.feet_w.copy()
    meas[:, 0] -= 0.08  # both feet landed 8 cm behind the plan
    rate = p.cfg.foot_track_rate
    _update(p, meas, 10)
    np.testing.assert_allclose(p.feet_w[:, 0], -rate * 10 * DT, atol=1e-9)  # rate-limited, not a jump
    _update(p, meas, 200)
    np.testing.assert_allclose(p.feet_w[:, :2], meas[:, :2], atol=1e-9)
    np.testing.assert_allclose(p.path_xy, meas[:, :2].mean(0), atol=1e-9)  # the path stays between the feet


def test_without_measured_feet_the_plan_is_kinematic():
    p = _standing_planner()
    _update(p, None, 5)
    before = p.feet_w.copy()
    _update(p, None, 50)
    np.testing.assert_allclose(p.feet_w, before)


def test_feet_are_not_pulled_while_walking():
    p = _standing_planner()
    com = np.array([0.0, 0.0, 0.7])
    meas = p.feet_w.copy()
    meas[:, 0] -= 0.2
    for _ in range(20):  # a walk command: the gait owns the feet
        p.update(BaseCommand(vx=0.2, height=0.74), com, np.zeros(3), np.array([0.0, 0.0, 0.74]), DT, meas)
    assert p.feet_w[:, 0].min() > -0.01
