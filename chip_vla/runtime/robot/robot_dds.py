"""The real (or loopback) Unitree G1 over unitree_sdk2 DDS: ``rt/lowstate`` in, ``rt/lowcmd`` out at 500 Hz.

:class:`DDSRobot` is the robot counterpart of :class:`chip_vla.runtime.sim.physics.G1Sim`: ``apply(MotorCommand)``
and ``proprio()``, so the same :class:`~chip_vla.runtime.control.controller.LocalController` drives either
(:class:`RobotControlLoop` is the counterpart of ``SimControlLoop``). A publisher thread runs at
``rate_hz`` (500 by default) and, every tick, against the **latest** state:

1. takes every pending ``LowState_``, rejects bad CRC / non-finite / wrong-size samples (counted in
   :attr:`DDSRobot.stats`), and keeps the newest valid one;
2. evaluates the newest :class:`MotorCommand`: the ``coupling`` blocks become feed-forward torque
   ``C (q_des - q) + E (dq_des - dq)`` at this tick's ``q, dq`` (the 500 Hz counterpart of the sim
   evaluating them every physics step); targets are clamped into the joint range (minus a margin) and
   the predicted motor torque ``kp (q_des - q) + kd (dq_des - dq) + tau_ff`` is clamped to the effort
   limit by adjusting ``tau_ff`` (:func:`evaluate_command`);
3. publishes a ``LowCmd_``: slots 0..28 enabled (``mode`` 1), ``mode_pr`` from the config,
   ``mode_machine`` copied from the latest ``LowState_``, Unitree's CRC.

Safety: the :class:`~chip_vla.runtime.robot.watchdog.Watchdog` (injectable clock, 100 ms by default) damps
when commands stop or states stop; the :class:`~chip_vla.runtime.robot.watchdog.EStop` damps immediately;
both latch. Damping is ``kp = 0, kd = damping_kd, tau = 0`` on all 29 motors. Nothing is published
before the first valid ``LowState_`` (``mode_machine`` is unknown until then). ``dry_run`` prints the
commands instead of publishing them (it still reads ``rt/lowstate`` when a robot is there).

Python's GIL hands over between threads every 5 ms by default, which would starve a 500 Hz thread
next to a busy controller; ``gil_switch_interval_s`` (0.5 ms) lowers it for the process.

Limits and the command evaluation are in :mod:`chip_vla.runtime.control.motor_limits`, the transports (DDS,
in-memory, dry run) in :mod:`chip_vla.runtime.robot.robot_transport`; both are re-exported here.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from chip_vla.layout import NUM_JOINTS
from chip_vla.runtime.control.motor_limits import (
    G1_EFFORT,
    G1_JOINT_RANGE,
    Evaluated,
    MotorLimits,
    evaluate_command,
)
from chip_vla.runtime.control.types import MotorCommand, Proprio
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.robot import dds_messages as dm
from chip_vla.runtime.robot.robot_transport import (
    DdsTransport,
    DryRunTransport,
    LowLevelTransport,
    MemoryTransport,
    TransportError,
)
from chip_vla.runtime.robot.watchdog import Clock, EStop, Watchdog, WatchdogConfig

__all__ = ["DDSRobot", "DdsTransport", "DryRunTransport", "Evaluated", "G1_EFFORT", "G1_JOINT_RANGE",
           "LowLevelTransport", "MemoryTransport", "MotorLimits", "RobotConfig", "RobotError",
           "RobotStats", "TransportError", "evaluate_command", "proprio_from_lowstate"]

RobotMode = str  # 'no_state' | 'waiting' | 'active' | 'damping' | 'estop'


class RobotError(ChipRuntimeError, RuntimeError):
    """The robot backend cannot do what was asked (no state in time, bad command shape, ...)."""


@dataclass(frozen=True)
class RobotConfig:
    """The DDS robot backend."""

    # ---- transport
    domain_id: int = 0  # DDS domain (the G1 uses 0)
    interface: str | None = "lo"  # network interface to the robot, e.g. "enp2s0"; "lo" for chip-vla sim-robot
    lowcmd_topic: str = "rt/lowcmd"
    lowstate_topic: str = "rt/lowstate"
    odom_topic: str | None = "rt/sportmodestate"  # base position/velocity (SportModeState_); None: not used
    # ---- publisher
    rate_hz: float = 500.0  # LowCmd rate [Hz]
    mode_pr: int = 0  # 0: ankle pitch/roll (PR) mode, as Unitree's G1 examples
    gil_switch_interval_s: float | None = 0.0005  # sys.setswitchinterval for the process (None: leave it)
    # ---- safety
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    damping_kd: float = 2.0  # motor damping in damping mode [N m s/rad]
    joint_margin: float = 0.02  # targets are clamped this far inside the joint range [rad]
    torque_fraction: float = 1.0  # predicted torque is clamped to this fraction of the effort limit
    # ---- dry run
    dry_run: bool = False  # print commands instead of publishing them
    print_every: int = 50  # dry run: print every N-th command (50 = 10 Hz at 500 Hz)
    # ---- proprioception
    nominal_base_height: float = 0.76  # base z reported when no odometry arrives [m]

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"RobotConfig.rate_hz must be in [10, 2000], got {self.rate_hz}")
        if self.damping_kd < 0:
            raise ValueError(f"RobotConfig.damping_kd must be >= 0, got {self.damping_kd}")
        if not 0.0 < self.torque_fraction <= 1.0:
            raise ValueError(f"RobotConfig.torque_fraction must be in (0, 1], got {self.torque_fraction}")
        if self.print_every < 1:
            raise ValueError(f"RobotConfig.print_every must be >= 1, got {self.print_every}")


def _check_command(cmd: MotorCommand) -> None:
    for name in ("q", "dq", "kp", "kd", "tau"):
        v = np.asarray(getattr(cmd, name))
        if v.shape != (NUM_JOINTS,):
            raise RobotError(f"MotorCommand.{name} has shape {v.shape}, expected ({NUM_JOINTS},)")
        if not np.all(np.isfinite(v)):
            raise RobotError(f"MotorCommand.{name} contains NaN/inf")
    if np.any(np.asarray(cmd.kp) < 0) or np.any(np.asarray(cmd.kd) < 0):
        raise RobotError("MotorCommand kp/kd must be >= 0")


# ----------------------------------------------------------------------------- the robot
@dataclass
class RobotStats:
    ticks: int = 0
    published: int = 0
    overruns: int = 0  # ticks that ended more than one period after their start time
    lost_ticks: int = 0  # ticks skipped because the thread fell more than max_lag behind
    states_ok: int = 0
    states_rejected: dict[str, int] = field(default_factory=dict)  # reason (first words) -> count
    last_reject: str | None = None
    q_clamped_ticks: int = 0
    torque_clamped_ticks: int = 0
    mode_log: list[tuple[float, str, str]] = field(default_factory=list)  # (t, mode, reason)


def _reject_key(reason: str) -> str:
    return reason.split(":")[0]


class DDSRobot:
    """The G1 behind unitree_sdk2 DDS, with the same ``apply`` / ``proprio`` surface as the sim."""

    def __init__(self, config: RobotConfig | None = None, limits: MotorLimits | None = None,
                 transport: LowLevelTransport | None = None, clock: Clock = time.monotonic) -> None:
        self.cfg = config or RobotConfig()
        self.limits = limits or MotorLimits.g1()
        self.clock = clock
        if transport is None:
            transport = DdsTransport(self.cfg, publish=not self.cfg.dry_run)
        if self.cfg.dry_run and not isinstance(transport, DryRunTransport):
            transport = DryRunTransport(transport, self.cfg.print_every)
        self.transport = transport
        self.watchdog = Watchdog(self.cfg.watchdog, clock)
        self.estop_latch = EStop()
        self.stats = RobotStats()
        self._lock = threading.Lock()
        self._state: np.ndarray | None = None
        self._state_t: float | None = None
        self._odom: tuple[np.ndarray, np.ndarray] | None = None
        self._cmd: MotorCommand | None = None
        self._rec = dm.new_lowcmd()
        self._mode: RobotMode = "no_state"
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tick_times: deque[float] = deque(maxlen=1000)
        self.on_mode_change: Callable[[str, str], None] | None = None

    # ------------------------------------------------------------------ commands and state
    def apply(self, cmd: MotorCommand) -> None:
        """Set the command the publisher evaluates from now on (feeds the watchdog)."""
        _check_command(cmd)
        with self._lock:
            self._cmd = cmd
        self.watchdog.command_received()

    def proprio(self) -> Proprio | None:
        """Proprioception from the newest valid ``LowState_`` (None before the first one)."""
        with self._lock:
            rec, t, odom = self._state, self._state_t, self._odom
        if rec is None:
            return None
        return proprio_from_lowstate(rec, odom, self.cfg.nominal_base_height, t or 0.0)

    def wait_for_state(self, timeout_s: float = 5.0) -> Proprio:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pr = self.proprio()
            if pr is not None:
                return pr
            if self._thread is None:
                self.tick()
            time.sleep(0.005)
        raise RobotError(f"no valid {self.cfg.lowstate_topic} within {timeout_s:.1f} s on DDS domain "
                         f"{self.cfg.domain_id}, interface {self.cfg.interface!r} (is the robot / chip-vla sim-robot up?"
                         f" rejected so far: {self.stats.states_rejected or 'none'})")

    @property
    def mode(self) -> RobotMode:
        return self._mode

    def estop(self, reason: str = "e-stop") -> None:
        self.estop_latch.trigger(reason)

    def release_estop(self) -> None:
        self.estop_latch.release()

    def rearm(self) -> None:
        """Leave a watchdog trip; the next command resumes control."""
        self.watchdog.rearm()

    # ------------------------------------------------------------------ one publisher tick
    def _poll(self, now: float) -> None:
        newest = None
        for data in self.transport.poll_state():
            try:
                rec = dm.lowstate_from_wire(data)
                errors = dm.lowstate_errors(rec)
            except dm.MessageError as e:
                errors = [str(e)]
            if errors:
                key = _reject_key(errors[0])
                self.stats.states_rejected[key] = self.stats.states_rejected.get(key, 0) + 1
                self.stats.last_reject = "; ".join(errors)
                continue
            newest = rec
            self.stats.states_ok += 1
        if newest is not None:
            with self._lock:
                self._state, self._state_t = newest, now
            self.watchdog.state_received(now)
        if self.stats.ticks % 10 == 0:
            odom = self.transport.poll_odom()
            if odom:
                try:
                    o = dm.odom_from_wire(odom[-1])
                except dm.MessageError:
                    o = None
                if o is not None:
                    with self._lock:
                        self._odom = o

    def _set_mode(self, mode: RobotMode, reason: str, now: float) -> None:
        if mode != self._mode:
            self._mode = mode
            self.stats.mode_log.append((now, mode, reason))
            if self.on_mode_change is not None:
                self.on_mode_change(mode, reason)

    def tick(self, now: float | None = None) -> np.ndarray | None:
        """Poll state, evaluate the command against it, publish one ``LowCmd_``; returns the record sent."""
        now = self.clock() if now is None else now
        self.stats.ticks += 1
        self._poll(now)
        with self._lock:
            state, cmd = self._state, self._cmd
        if state is None:
            self._set_mode("no_state", f"waiting for {self.cfg.lowstate_topic}", now)
            return None
        ms = state["motor_state"][: dm.NUM_BODY_MOTORS]
        q, dq = ms["q"].astype(float), ms["dq"].astype(float)
        trip = self.watchdog.check(now)
        if self.estop_latch.active:
            mode, reason = "estop", self.estop_latch.reason or "e-stop"
        elif trip is not None:
            mode, reason = "damping", trip
        elif cmd is None:
            mode, reason = "waiting", "no motor command yet"
        else:
            mode, reason = "active", ""
        self._set_mode(mode, reason, now)
        rec = self._rec
        rec["mode_pr"] = self.cfg.mode_pr
        rec["mode_machine"] = state["mode_machine"]
        m = rec["motor_cmd"]
        m["mode"][: dm.NUM_BODY_MOTORS] = 1
        if mode == "active":
            ev = evaluate_command(cmd, q, dq, self.limits, self.cfg.joint_margin, self.cfg.torque_fraction)
            m["q"][:NUM_JOINTS], m["dq"][:NUM_JOINTS] = ev.q, ev.dq
            m["kp"][:NUM_JOINTS], m["kd"][:NUM_JOINTS], m["tau"][:NUM_JOINTS] = ev.kp, ev.kd, ev.tau
            self.stats.q_clamped_ticks += int(ev.q_clamped.any())
            self.stats.torque_clamped_ticks += int(ev.torque_clamped.any())
        else:
            m["q"][:NUM_JOINTS], m["dq"][:NUM_JOINTS] = q, 0.0
            m["kp"][:NUM_JOINTS], m["kd"][:NUM_JOINTS], m["tau"][:NUM_JOINTS] = 0.0, self.cfg.damping_kd, 0.0
        self.transport.write_cmd(dm.lowcmd_to_wire(rec))
        self.stats.published += 1
        return rec.copy()

    # ------------------------------------------------------------------ thread
    def start(self) -> DDSRobot:
        if self._thread is not None:
            return self
        if self.cfg.gil_switch_interval_s is not None:
            sys.setswitchinterval(self.cfg.gil_switch_interval_s)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="g1-lowcmd", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        # Fixed-rate schedule: a late tick is followed by the next one at once (catch-up) as long as the
        # thread is less than max_lag behind; beyond that the schedule restarts from now (ticks are lost).
        period = 1.0 / self.cfg.rate_hz
        max_lag = max(0.02, 5 * period)
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.tick()
            now = time.monotonic()
            self._tick_times.append(now)
            if now - next_t > period:
                self.stats.overruns += 1
            next_t += period
            delay = next_t - now
            if delay > 0:
                time.sleep(delay)
            elif delay < -max_lag:
                self.stats.lost_ticks += int(-delay / period)
                next_t = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def tick_rate_hz(self) -> float:
        """Publisher rate over the last (up to) 1000 ticks [Hz]."""
        t = list(self._tick_times)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0

    def __enter__(self) -> DDSRobot:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def proprio_from_lowstate(rec: np.ndarray, odom: tuple[np.ndarray, np.ndarray] | None,
                          nominal_height: float, t: float) -> Proprio:
    """Proprio from a ``LowState_`` record: motors 0..28, the pelvis IMU (wxyz, body-frame gyro), odometry."""
    ms = rec["motor_state"][: dm.NUM_BODY_MOTORS]
    imu = rec["imu_state"]
    if odom is not None:
        pos, vel = odom
    else:
        pos, vel = np.array([0.0, 0.0, nominal_height]), np.zeros(3)
    return Proprio(q=ms["q"].astype(float), dq=ms["dq"].astype(float), base_pos=pos.copy(),
                   base_quat=imu["quaternion"].astype(float), base_linvel=vel.copy(),
                   base_angvel=imu["gyroscope"].astype(float), time=t)


def __getattr__(name: str):
    """``RobotControlLoop`` and ``estop_on_signals`` moved to :mod:`chip_vla.runtime.robot.control_loop`
    (0.2); the old import path works for one release."""
    if name in ("RobotControlLoop", "estop_on_signals"):
        import warnings

        from chip_vla.runtime.robot import control_loop

        warnings.warn(f"chip_vla.runtime.robot.robot_dds.{name} moved to chip_vla.runtime.robot.control_loop",
                      DeprecationWarning, stacklevel=2)
        return getattr(control_loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
