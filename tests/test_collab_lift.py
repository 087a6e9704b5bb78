"""A short two-robot lift: the planned, scripted pair raises box35 at least 10 cm by the end of the lift phase.

(The 5 s hold is not asserted: at 1/k 0.04 it is not met yet, docs/collab.md "Measured".)
"""

from __future__ import annotations

from chip_vla.tasks.collab.trial import CollabConfig, CollabWorld, run_collab_trial

LIFT_END_S = 11.0  # settle 0.5 + raise 1.5 + approach 2 + touch 1 + grasp 1 + squeeze 1 + lift 4


def test_two_robots_lift_box35_ten_centimetres():
    world = CollabWorld(CollabConfig(object="box35", compliance=0.04, start_back_m=0.0))
    res, hands = run_collab_trial(world, 1007, time_limit_s=LIFT_END_S)
    assert res.layout["lifted_ever"], (res.failure_mode, res.reason)
    assert res.failure_mode != "fell"
    assert all(f > 0.5 for f in hands["peak_n"])  # all four hands touched the box
    assert res.layout["plan"]["budget_kg"] > res.layout["mass_kg"]
