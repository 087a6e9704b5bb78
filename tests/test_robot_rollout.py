"""The rollout runner against the loopback robot over DDS on lo (issue 7: `chip-vla rollout --robot dds`)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

DOMAIN = 150 + (os.getpid() % 40)  # DDS domains DOMAIN and DOMAIN + 40 (<= 229; ids stop at 232)


def test_runner_drives_the_loopback_robot_asynchronously(pipeline):
    from chip_vla.runtime.control.controller import ModelBasedController
    from chip_vla.runtime.control.motor_limits import MotorLimits
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.robot.cameras import FakeFrameSource
    from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotConfig
    from chip_vla.runtime.robot.robot_rollout import RobotSession, run_robot_rollout
    from chip_vla.runtime.robot.sim_robot import SimRobotConfig, start_sim_robot
    from chip_vla.runtime.robot.watchdog import WatchdogConfig
    from chip_vla.runtime.rollout import RunnerConfig, make_runner
    from chip_vla.tasks import load_task

    g1 = build_model()
    handle = start_sim_robot(SimRobotConfig(domain_id=DOMAIN, assist="hold"), g1)
    wd = WatchdogConfig(command_timeout_s=0.5, state_timeout_s=0.5)  # logic, not timing, on a loaded machine
    robot = DDSRobot(RobotConfig(domain_id=DOMAIN, watchdog=wd), limits=MotorLimits.from_model(g1)).start()
    runner = make_runner(checkpoint=str(pipeline["run"]), config=RunnerConfig(asynchronous=True))
    try:
        session = RobotSession(robot, ModelBasedController(g1), FakeFrameSource(32, 32), load_task("box_lift"))
        res = run_robot_rollout(session, runner, duration_s=1.5, seed=3)
        applied = handle.robot.last_applied
        # while both still run: the observation the policy saw came from the robot (joints over DDS, poses by FK)
        obs = session.observation()
        sim_q = handle.robot.sim.d.qpos[g1.joint_qpos].copy()
    finally:
        runner.close()
        robot.stop()
        stats = handle.stop()
    assert res.ended_by == "duration" and res.steps == 30, res
    # chunks were asked for every 8 policy steps (asynchronously: the last may still be in flight)
    assert res.policy["queries"] >= 3 and res.policy["n_errors"] == 0, res.policy
    assert res.robot["states_rejected"] == {}
    assert stats.cmds_rejected == {} and stats.cmds_applied > 50  # valid CRC, 29 motors, echoed mode_machine
    assert applied is not None and applied.kp.max() > 10.0  # the controller's stiffness reached the motors
    assert obs.state.shape == (58,) and np.all(np.isfinite(obs.state))
    diff = np.abs(obs.state[:29] - sim_q)  # a few ms of DDS lag on arms the untrained policy moves
    assert np.median(diff) < 0.03 and diff.max() < 0.3, diff


def test_rollout_cli_refuses_the_expert_on_a_robot(capsys):
    from chip_vla import cli

    assert cli.main(["rollout", "--robot", "dds", "--task", "box_lift", "--no-progress"]) == 2
    assert "privileged" in capsys.readouterr().err


def test_rollout_cli_over_dds_with_the_loopback_robot(pipeline, capsys):
    from chip_vla import cli

    assert cli.main(["rollout", "--robot", "dds", "--start-sim-robot", "--domain", str(DOMAIN + 40), "--camera", "fake",
                     "--checkpoint", str(pipeline["run"]), "--task", "box_lift", "--duration", "1.0",
                     "--no-progress"]) in (0, 1)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["policy"]["queries"] >= 1 and out["sim_robot"]["cmds_rejected"] == {}
