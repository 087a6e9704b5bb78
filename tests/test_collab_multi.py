"""Two G1s in one MuJoCo scene: prefixed names that do not clash, both standing on their own controllers."""

from __future__ import annotations

from collections import Counter

import mujoco
import numpy as np
import pytest

from chip_vla.runtime.control.controller import ModelBasedController
from chip_vla.runtime.control.types import BaseCommand, ControlInput
from chip_vla.runtime.g1 import build_model
from chip_vla.runtime.sim.multi import (
    MultiControlLoop,
    MultiG1Sim,
    RobotPlacement,
    build_multi_spec,
    robot_prefix,
)

PLACEMENTS = [RobotPlacement((-0.6, 0.1), 0.0), RobotPlacement((0.6, -0.1), np.pi)]


@pytest.fixture(scope="module")
def scene():
    model = build_multi_spec(PLACEMENTS).compile()
    return model, build_model()


def test_names_do_not_clash(scene):
    model, g1 = scene
    single = g1.model
    for obj, n_multi, n_single in ((mujoco.mjtObj.mjOBJ_BODY, model.nbody, single.nbody),
                                   (mujoco.mjtObj.mjOBJ_JOINT, model.njnt, single.njnt),
                                   (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu, single.nu),
                                   (mujoco.mjtObj.mjOBJ_SITE, model.nsite, single.nsite),
                                   (mujoco.mjtObj.mjOBJ_CAMERA, model.ncam, single.ncam)):
        names = [mujoco.mj_id2name(model, obj, i) for i in range(n_multi)]
        named = [n for n in names if n]
        assert not [n for n, c in Counter(named).items() if c > 1], obj
        for r in range(2):  # every robot element once per robot, under its prefix
            own = {n.removeprefix(robot_prefix(r)) for n in named if n.startswith(robot_prefix(r))}
            single_names = {mujoco.mj_id2name(single, obj, i) for i in range(n_single)} - {None, "world", "floor", "scene"}
            assert single_names <= own, (obj, sorted(single_names - own)[:5])
    assert model.nu == 2 * single.nu


def test_two_robots_stand_on_their_own_controllers(scene):
    model, g1 = scene
    sim = MultiG1Sim(model, PLACEMENTS)
    ctrls = [ModelBasedController(g1) for _ in PLACEMENTS]
    loop = MultiControlLoop(sim, ctrls, g1)
    loop.reset()
    start = [sim.proprio(i).base_pos.copy() for i in range(2)]
    holds = [ControlInput(c.current_targets(), np.zeros(2), np.zeros(2), BaseCommand(height=0.74)) for c in ctrls]
    # robot 1 raises its left wrist 10 cm; robot 0 holds: each controller drives only its own robot
    holds[1].targets.pos[1, 2] += 0.10
    fns = [lambda c, p, h=h: c.step(h, p) for h in holds]
    for _ in range(200):
        loop.step(fns)
    for i, pl in enumerate(PLACEMENTS):
        p = sim.proprio(i)
        assert np.linalg.norm(p.base_pos[:2] - np.array(pl.xy)) < 0.05
        assert abs(p.base_pos[2] - start[i][2]) < 0.05
        yaw = 2 * np.arctan2(p.base_quat[3], p.base_quat[0])
        assert abs(np.angle(np.exp(1j * (yaw - pl.yaw)))) < 0.1
    w0, _ = sim.three_point_w(0)
    w1, _ = sim.three_point_w(1)
    lift0 = w0[1, 2] - w0[2, 2]
    lift1 = w1[1, 2] - w1[2, 2]
    assert abs(lift0) < 0.03 and lift1 > 0.07, (lift0, lift1)
