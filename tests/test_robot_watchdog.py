"""The DDS robot backend's logic on an in-memory transport and a fake clock: watchdog, e-stop, clamps, coupling."""

from __future__ import annotations

import io

import numpy as np
import pytest

from chip_vla.runtime.control.types import MotorCommand
from chip_vla.runtime.robot import dds_messages as dm
from chip_vla.runtime.robot.robot_dds import (
    DDSRobot,
    DryRunTransport,
    MemoryTransport,
    MotorLimits,
    RobotConfig,
    RobotError,
    evaluate_command,
)
from chip_vla.runtime.robot.watchdog import Watchdog, WatchdogConfig

DT = 0.002  # 500 Hz ticks


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def state_wire(q: np.ndarray, dq: np.ndarray | None = None, mode_machine: int = 5) -> bytes:
    rec = dm.new_lowstate()
    rec["mode_machine"] = mode_machine
    rec["motor_state"]["q"][:29] = q
    rec["motor_state"]["dq"][:29] = 0.0 if dq is None else dq
    return dm.lowstate_to_wire(rec)


def make_robot(**cfg) -> tuple[DDSRobot, MemoryTransport, FakeClock]:
    clock = FakeClock()
    tr = MemoryTransport()
    robot = DDSRobot(RobotConfig(**cfg), transport=tr, clock=clock)
    return robot, tr, clock


def hold_cmd(q: np.ndarray, kp: float = 40.0, kd: float = 1.0) -> MotorCommand:
    n = len(q)
    return MotorCommand(q.copy(), np.zeros(n), np.full(n, kp), np.full(n, kd), np.zeros(n))


def sent(tr: MemoryTransport) -> np.ndarray:
    rec = dm.lowcmd_from_wire(tr.written[-1])
    assert dm.crc_ok(rec), "every published LowCmd carries Unitree's CRC"
    return rec


def run_ticks(robot, tr, clock, q, seconds: float, apply: MotorCommand | None = None, state: bool = True) -> None:
    for _ in range(int(round(seconds / DT))):
        clock.t += DT
        if state:
            tr.push_state(state_wire(q))
        if apply is not None:
            robot.apply(apply)
        robot.tick()


_LIM = MotorLimits.g1()
Q0 = 0.5 * (_LIM.q_min + _LIM.q_max) + np.linspace(-0.05, 0.05, 29)  # inside every joint range


def test_nothing_published_before_state_then_mode_machine_copied():
    robot, tr, clock = make_robot(mode_pr=0)
    assert robot.tick() is None and len(tr.written) == 0 and robot.mode == "no_state"
    tr.push_state(state_wire(Q0, mode_machine=7))
    robot.tick()
    rec = sent(tr)
    assert robot.mode == "waiting"  # state but no command yet: damping
    assert int(rec["mode_machine"]) == 7 and int(rec["mode_pr"]) == 0
    assert dm.lowcmd_errors(rec, mode_machine=7) == []  # 29 enabled slots, valid CRC
    np.testing.assert_allclose(rec["motor_cmd"]["kp"][:29], 0.0)


def test_watchdog_damps_when_commands_stop_and_latches():
    robot, tr, clock = make_robot(damping_kd=3.0)
    cmd = hold_cmd(Q0 + 0.05)
    run_ticks(robot, tr, clock, Q0, 0.05, apply=cmd)
    last_cmd_t = clock.t
    assert robot.mode == "active"
    np.testing.assert_allclose(sent(tr)["motor_cmd"]["kp"][:29], 40.0)
    np.testing.assert_allclose(sent(tr)["motor_cmd"]["q"][:29], Q0 + 0.05, atol=1e-6)
    # the command stream stops; the publisher keeps going on the last command until the timeout
    while clock.t - last_cmd_t <= 0.1 - 1e-9:
        run_ticks(robot, tr, clock, Q0, DT)
        if clock.t - last_cmd_t <= 0.1:
            assert robot.mode == "active", f"damped early, at {clock.t - last_cmd_t:.3f} s"
    run_ticks(robot, tr, clock, Q0, DT)
    assert robot.mode == "damping"
    assert clock.t - last_cmd_t <= 0.1 + 2 * DT  # within one tick of the 100 ms limit
    rec = sent(tr)
    m = rec["motor_cmd"]
    np.testing.assert_allclose(m["kp"][:29], 0.0)
    np.testing.assert_allclose(m["kd"][:29], 3.0)
    np.testing.assert_allclose(m["q"][:29], Q0, atol=1e-6)  # holds where it is, no stiffness
    np.testing.assert_allclose(m["tau"][:29], 0.0)
    assert "command timeout" in robot.watchdog.reason
    # latched: fresh commands do not resume control by themselves
    run_ticks(robot, tr, clock, Q0, 0.02, apply=cmd)
    assert robot.mode == "damping"
    robot.rearm()
    run_ticks(robot, tr, clock, Q0, 0.01, apply=cmd)
    assert robot.mode == "active"


def test_watchdog_damps_when_state_stops():
    robot, tr, clock = make_robot()
    cmd = hold_cmd(Q0)
    run_ticks(robot, tr, clock, Q0, 0.02, apply=cmd)
    assert robot.mode == "active"
    run_ticks(robot, tr, clock, Q0, 0.098, apply=cmd, state=False)
    assert robot.mode == "active"
    run_ticks(robot, tr, clock, Q0, 0.006, apply=cmd, state=False)
    assert robot.mode == "damping" and "state timeout" in robot.watchdog.reason
    np.testing.assert_allclose(sent(tr)["motor_cmd"]["kp"][:29], 0.0)


def test_estop_damps_at_once_and_latches():
    robot, tr, clock = make_robot()
    cmd = hold_cmd(Q0)
    run_ticks(robot, tr, clock, Q0, 0.01, apply=cmd)
    robot.estop("operator")
    run_ticks(robot, tr, clock, Q0, DT, apply=cmd)
    assert robot.mode == "estop"
    np.testing.assert_allclose(sent(tr)["motor_cmd"]["kp"][:29], 0.0)
    run_ticks(robot, tr, clock, Q0, 0.05, apply=cmd)
    assert robot.mode == "estop"
    robot.release_estop()
    run_ticks(robot, tr, clock, Q0, DT, apply=cmd)
    assert robot.mode == "active"


def test_coupling_evaluated_against_latest_state():
    robot, tr, clock = make_robot()
    idx = np.array([15, 16, 17])
    C = np.array([[0.0, 2.0, -1.0], [2.0, 0.0, 0.5], [-1.0, 0.5, 0.0]])
    E = np.array([[0.0, 0.1, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    cmd = hold_cmd(Q0, kp=10.0)
    cmd.coupling = [(idx, C, E)]
    taus = []
    for dq_shift in (0.0, 0.3):
        q = Q0.copy()
        q[idx] += [0.01, -0.02, 0.03] if dq_shift else 0.0
        dq = np.zeros(29)
        dq[idx] = dq_shift
        clock.t += DT
        tr.push_state(state_wire(q, dq))
        robot.apply(cmd)
        robot.tick()
        taus.append((sent(tr)["motor_cmd"]["tau"][idx].astype(float), q, dq))
    (tau0, _, _), (tau1, q1, dq1) = taus
    np.testing.assert_allclose(tau0, 0.0, atol=1e-6)  # at the target: no coupling torque
    expect = C @ (Q0[idx] - q1[idx]) + E @ (0.0 - dq1[idx])
    np.testing.assert_allclose(tau1, expect, atol=1e-5)


def test_joint_and_torque_clamps():
    limits = MotorLimits.g1()
    q = np.zeros(29)
    cmd = hold_cmd(q, kp=100.0)
    cmd.q[18] = 5.0  # elbow far beyond its range
    cmd.tau[20] = 50.0  # wrist pitch: 5 N m motor
    ev = evaluate_command(cmd, q, np.zeros(29), limits, joint_margin=0.02)
    assert ev.q[18] == pytest.approx(limits.q_max[18] - 0.02)
    assert ev.q_clamped[18] and not ev.q_clamped[0]
    pred = ev.kp * (ev.q - q) + ev.tau
    assert np.all(np.abs(pred) <= limits.effort + 1e-9)
    assert pred[20] == pytest.approx(5.0) and pred[18] == pytest.approx(25.0)
    assert ev.torque_clamped[20] and ev.torque_clamped[18] and not ev.torque_clamped[0]


def test_bad_states_rejected_and_last_valid_kept():
    robot, tr, clock = make_robot()
    tr.push_state(state_wire(Q0))
    robot.tick()
    bad = bytearray(state_wire(Q0 + 1.0))
    bad[-1] ^= 0xFF  # CRC
    tr.push_state(bytes(bad))
    tr.push_state(state_wire(Q0 + 1.0)[:-56])  # one motor slot short
    clock.t += DT
    robot.tick()
    np.testing.assert_allclose(robot.proprio().q, Q0, atol=1e-6)
    assert robot.stats.states_rejected == {"bad CRC": 1, "LowState_": 1}
    assert "expected 2088" in robot.stats.last_reject


def test_bad_command_shape_raises():
    robot, _, _ = make_robot()
    with pytest.raises(RobotError, match=r"shape \(28,\)"):
        robot.apply(hold_cmd(np.zeros(28)))
    bad = hold_cmd(np.zeros(29))
    bad.q[0] = np.inf
    with pytest.raises(RobotError, match="NaN/inf"):
        robot.apply(bad)


def test_dry_run_prints_and_publishes_nothing():
    clock = FakeClock()
    inner = MemoryTransport()
    out = io.StringIO()
    robot = DDSRobot(RobotConfig(dry_run=True, print_every=5), transport=DryRunTransport(inner, 5, out),
                     clock=clock)
    run_ticks(robot, inner, clock, Q0, 20 * DT, apply=hold_cmd(Q0))
    assert len(inner.written) == 0
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and all(line.startswith("[dry-run] lowcmd") for line in lines)
    assert "enabled=29" in lines[-1] and "kp=[40.0,40.0]" in lines[-1]


def test_watchdog_unit():
    t = [0.0]
    wd = Watchdog(WatchdogConfig(command_timeout_s=0.05, state_timeout_s=0.2), clock=lambda: t[0])
    assert wd.check() is None and not wd.armed  # nothing to time out before the first command
    wd.command_received()
    wd.state_received()
    t[0] = 0.05
    assert wd.check() is None
    t[0] = 0.051
    assert "command timeout" in wd.check()
    wd.command_received()
    assert wd.tripped  # latched
    wd.rearm()
    assert wd.check() is None and not wd.armed
    with pytest.raises(ValueError, match="command_timeout_s"):
        WatchdogConfig(command_timeout_s=0.0)


def test_signal_triggers_estop():
    import os
    import signal

    from chip_vla.runtime.robot.control_loop import estop_on_signals

    robot, tr, clock = make_robot()
    previous = estop_on_signals(robot, (signal.SIGUSR1,))
    try:
        run_ticks(robot, tr, clock, Q0, 0.01, apply=hold_cmd(Q0))
        os.kill(os.getpid(), signal.SIGUSR1)
        run_ticks(robot, tr, clock, Q0, DT, apply=hold_cmd(Q0))
        assert robot.mode == "estop" and robot.estop_latch.reason == "signal SIGUSR1"
        np.testing.assert_allclose(sent(tr)["motor_cmd"]["kp"][:29], 0.0)  # still publishing: damping
    finally:
        signal.signal(signal.SIGUSR1, previous[signal.SIGUSR1])
