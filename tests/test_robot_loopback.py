"""The robot backend against the loopback robot (MuJoCo G1 behind DDS on ``lo``): real DDS traffic, no wall-clock asserts."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

pytest.importorskip("unitree_sdk2py")
pytest.importorskip("cyclonedds")

from chip_vla.runtime import dds_messages as dm  # noqa: E402
from chip_vla.runtime.robot.control_loop import RobotControlLoop  # noqa: E402
from chip_vla.runtime.robot.robot_dds import DDSRobot, MotorLimits, RobotConfig  # noqa: E402
from chip_vla.runtime.robot.sim_robot import SimRobotConfig, start_sim_robot  # noqa: E402
from chip_vla.runtime.robot.watchdog import WatchdogConfig  # noqa: E402

_BASE = 120 + (os.getpid() % 50) * 2  # DDS domain ids of this test process (two per process)


def wait_until(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def g1():
    from chip_vla.runtime.g1 import build_model

    return build_model()


def test_limits_table_matches_model(g1):
    a, b = MotorLimits.g1(), MotorLimits.from_model(g1)
    np.testing.assert_allclose(a.q_min, b.q_min, atol=1e-4)
    np.testing.assert_allclose(a.q_max, b.q_max, atol=1e-4)
    np.testing.assert_allclose(a.effort, b.effort)


def test_controller_through_loopback_robot_over_dds(g1):
    from chip_vla.runtime.control.controller import ModelBasedController

    domain = _BASE
    handle = start_sim_robot(SimRobotConfig(domain_id=domain, assist="hold"), g1)
    # a generous watchdog: a controller step on a loaded machine must not trip it (this test is about logic)
    wd = WatchdogConfig(command_timeout_s=0.5, state_timeout_s=0.5)
    robot = DDSRobot(RobotConfig(domain_id=domain, watchdog=wd), limits=MotorLimits.from_model(g1)).start()
    try:
        loop = RobotControlLoop(robot, ModelBasedController(g1))
        pr = loop.reset(timeout_s=20.0)
        sim = handle.robot.sim
        # state came back over DDS: joints and pelvis IMU of the sim (it keeps moving a little: loose tolerance)
        np.testing.assert_allclose(pr.q, sim.d.qpos[g1.joint_qpos], atol=0.02)
        np.testing.assert_allclose(pr.base_quat, sim.d.qpos[3:7], atol=0.02)
        wait_until(lambda: robot._odom is not None, 5.0, "odometry on rt/sportmodestate")
        from chip_vla.runtime.control.types import BaseCommand, ControlInput

        hold = ControlInput(targets=loop.controller.current_targets(), compliance=np.zeros(2), hands=np.zeros(2),
                            base=BaseCommand(height=float(pr.base_pos[2])))
        stiff_seen, recent_kd = 0, []
        for _ in range(300):  # a short run of the model-based controller holding the pose
            recent_kd = [np.asarray(loop.step(hold).kd, np.float32)] + recent_kd[:9]
            applied = handle.robot.last_applied
            if applied is not None and applied.kp.max() > 10.0:  # the controller's stiffness reached the motors
                stiff_seen += 1
                # what the sim applies is one of the controller's recent commands (DDS is a few ms behind)
                assert any(np.allclose(applied.kd, kd, rtol=1e-6) for kd in recent_kd)
            if stiff_seen >= 10 and handle.robot.stats.cmds_applied > 50:
                break
        assert stiff_seen >= 10, f"only {stiff_seen} controller commands seen by the sim robot"
        st = handle.robot.stats
        assert st.cmds_rejected == {}, st.last_reject  # every LowCmd had a valid CRC and 29 motors
        assert robot.stats.states_rejected == {} and robot.stats.states_ok > 20
        assert sim.pelvis_height() > 0.6
        # commands stop: the backend's watchdog damps, and the damping reaches the sim over DDS
        wait_until(lambda: robot.mode == "damping", 5.0, "watchdog damping")
        wait_until(lambda: handle.robot.last_applied.kp.max() == 0.0, 5.0, "damping applied by the sim robot")
        np.testing.assert_allclose(handle.robot.last_applied.kd, robot.cfg.damping_kd)
        assert "command timeout" in robot.watchdog.reason
    finally:
        robot.stop()
        handle.stop()


def test_malformed_messages_rejected_over_dds(g1):
    from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_

    from chip_vla.runtime.robot.dds_io import DdsDomain

    domain = _BASE + 1
    handle = start_sim_robot(SimRobotConfig(domain_id=domain, corrupt_state_crc=True), g1)
    robot = DDSRobot(RobotConfig(domain_id=domain)).start()
    try:
        writer = DdsDomain(domain).writer("rt/lowcmd", LowCmd_)
        good = dm.new_lowcmd()
        good["mode_machine"] = 5
        good["motor_cmd"]["mode"][:29] = 1
        bad_crc = dm.lowcmd_to_wire(good.copy())
        bad_crc = bad_crc[:-4] + bytes(b ^ 0x5A for b in bad_crc[-4:])
        g23 = good.copy()
        g23["motor_cmd"]["mode"][23:] = 0  # a 23-DoF command
        wrong_count = dm.lowcmd_to_wire(g23)

        def rejected() -> bool:
            writer.write(bad_crc)
            writer.write(wrong_count)
            r = handle.robot.stats.cmds_rejected
            return r.get("bad CRC", 0) > 0 and r.get("wrong motor count", 0) > 0

        wait_until(rejected, 20.0, "the sim robot to reject bad-CRC and 23-motor commands")
        assert handle.robot.stats.cmds_applied == 0  # nothing malformed was executed: the sim stayed in damping
        # the sim robot's states all carry a wrong CRC: the backend rejects them and never publishes
        wait_until(lambda: robot.stats.states_rejected.get("bad CRC", 0) > 5, 10.0, "states rejected for CRC")
        assert robot.proprio() is None and robot.stats.published == 0 and robot.mode == "no_state"
    finally:
        robot.stop()
        handle.stop()


def test_loopback_robot_in_its_own_process_drops_injected_commands(g1):
    """process=True: the sim robot runs in a spawned process; drop_cmd_frac drops LowCmd samples there."""
    domain = _BASE + 1
    handle = start_sim_robot(SimRobotConfig(domain_id=domain, assist="hold", drop_cmd_frac=0.5, drop_seed=3),
                             process=True)
    assert handle.process.is_alive() and handle.process.pid != os.getpid()
    assert handle.assists["base_assist"] == "hold"
    robot = DDSRobot(RobotConfig(domain_id=domain), limits=MotorLimits.from_model(g1)).start()
    try:
        robot.wait_for_state(20.0)
        wait_until(lambda: robot.stats.published > 400, 20.0, "400 LowCmd samples published")
    finally:
        robot.stop()
        st = handle.stop()
    assert not handle.process.is_alive()
    assert st.steps > 0 and st.cpu_s > 0
    assert st.cmds_dropped > 0 and st.cmds_received > 0
    frac = st.cmds_dropped / (st.cmds_dropped + st.cmds_received)
    assert 0.3 < frac < 0.7, frac  # 50 % drawn per sample
    with pytest.raises(ValueError, match="drop_cmd_frac"):
        SimRobotConfig(drop_cmd_frac=1.0)
