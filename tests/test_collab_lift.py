"""A short two-robot lift: the planned, scripted pair raises box35 at least 10 cm by the end of the lift phase.

The closed loop is chaotic (contact-rich, two whole-body controllers): a change of floating-point rounding (BLAS
thread count, CPU) flips single seeds, so the test asks for two lifts out of three seeds, not one chosen seed.
At 1/k 0.04 the bench measures 7/10 lifted (bench/collab.py); the 5 s hold is not asserted (docs/collab.md).
"""

from __future__ import annotations

from chip_vla.tasks.collab.trial import CollabConfig, CollabWorld, run_collab_trial

LIFT_END_S = 11.0  # settle 0.5 + raise 1.5 + approach 2 + touch 1 + grasp 1 + squeeze 1 + lift 4
SEEDS = (1000, 1002, 1007)


def test_two_robots_lift_box35_ten_centimetres():
    world = CollabWorld(CollabConfig(object="box35", compliance=0.04, start_back_m=0.0))
    outcomes = []
    for seed in SEEDS:
        res, hands = run_collab_trial(world, seed, time_limit_s=LIFT_END_S)
        outcomes.append((seed, res.layout["lifted_ever"], res.failure_mode, res.reason, hands["peak_n"]))
        assert res.failure_mode != "fell", outcomes[-1]
        assert res.layout["plan"]["budget_kg"] > res.layout["mass_kg"]
    lifted = [o for o in outcomes if o[1]]
    assert len(lifted) >= 2, outcomes
    assert all(all(f > 0.5 for f in o[4]) for o in lifted)  # all four hands touched every lifted box
