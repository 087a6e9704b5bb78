"""The controller on the robot: a :class:`LocalController` paced at its control rate over a :class:`DDSRobot`,
and the e-stop on SIGINT / SIGTERM."""

from __future__ import annotations

import time

from chip_vla.runtime.control.controller import LocalController
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio
from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotError


class RobotControlLoop:
    """A LocalController driving a :class:`DDSRobot` at the control rate (the counterpart of SimControlLoop)."""

    def __init__(self, robot: DDSRobot, controller: LocalController, control_dt: float | None = None) -> None:
        self.robot = robot
        self.controller = controller
        self.control_dt = float(control_dt or controller.control_dt)
        self.last_command: MotorCommand | None = None
        self._next_t: float | None = None
        self.late_steps = 0
        warm_up = getattr(controller, "warm_up", None)  # load compiled code before the command thread needs the GIL
        if warm_up is not None:
            warm_up()

    def reset(self, timeout_s: float = 5.0) -> Proprio:
        pr = self.robot.wait_for_state(timeout_s)
        self.controller.reset(pr)
        self._next_t = None
        return pr

    def step(self, cmd: ControlInput, pace: bool = True) -> MotorCommand:
        """One control step on the newest state; sleeps to the next control tick when ``pace``."""
        pr = self.robot.proprio()
        if pr is None:
            raise RobotError("no robot state: call reset() first")
        mc = self.controller.step(cmd, pr)
        self.robot.apply(mc)
        self.last_command = mc
        if pace:
            now = time.monotonic()
            self._next_t = (self._next_t or now) + self.control_dt
            delay = self._next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                self.late_steps += 1
                self._next_t = time.monotonic()
        return mc


def estop_on_signals(robot: DDSRobot, signals: tuple[int, ...] | None = None) -> dict[int, object]:
    """Make the given signals (default SIGINT, SIGTERM) trigger the robot's e-stop instead of killing the process.

    The publisher thread keeps sending damping after the signal, which is what the motors need; the
    caller decides when to stop the process. Returns the previous handlers (for ``signal.signal``).
    Call from the main thread.
    """
    import signal

    signals = signals or (signal.SIGINT, signal.SIGTERM)
    previous = {}
    for sig in signals:
        previous[sig] = signal.signal(sig, lambda s, _f: robot.estop(f"signal {signal.Signals(s).name}"))
    return previous
