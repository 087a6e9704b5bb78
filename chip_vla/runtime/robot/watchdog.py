"""Safety latches of the robot backend: a command/state watchdog and an e-stop, both on an injectable clock.

The watchdog trips when the newest motor command or the newest valid robot state is older than
its timeout (default 100 ms each). A trip is **latched**: the robot stays in damping until
:meth:`Watchdog.rearm` is called, even if commands come back (a controller that stalled for
100 ms is not trusted to resume by itself). Before the first command arrives the watchdog is not
armed (the backend damps anyway: there is nothing to execute).

The e-stop is a latch too; :meth:`EStop.release` is the only way out. Both take their time from a
``clock`` callable [s] so tests drive them without sleeping.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

Clock = Callable[[], float]


@dataclass(frozen=True)
class WatchdogConfig:
    """Timeouts of the robot backend's watchdog."""

    command_timeout_s: float = 0.1  # newest MotorCommand older than this -> damping [s]
    state_timeout_s: float = 0.1  # newest valid LowState older than this -> damping [s]

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "state_timeout_s"):
            v = getattr(self, name)
            if not 0.0 < v <= 10.0:
                raise ValueError(f"WatchdogConfig.{name} must be in (0, 10] s, got {v}")


class Watchdog:
    """Latched command/state timeout monitor."""

    def __init__(self, config: WatchdogConfig | None = None, clock: Clock = time.monotonic) -> None:
        self.cfg = config or WatchdogConfig()
        self.clock = clock
        self._lock = threading.Lock()
        self.last_command_t: float | None = None
        self.last_state_t: float | None = None
        self.reason: str | None = None  # why it tripped (None: not tripped)
        self.tripped_at: float | None = None

    @property
    def tripped(self) -> bool:
        return self.reason is not None

    @property
    def armed(self) -> bool:
        """True once a command has arrived (the command timeout only counts from then)."""
        return self.last_command_t is not None

    def command_received(self, t: float | None = None) -> None:
        with self._lock:
            self.last_command_t = self.clock() if t is None else t

    def state_received(self, t: float | None = None) -> None:
        with self._lock:
            self.last_state_t = self.clock() if t is None else t

    def check(self, now: float | None = None) -> str | None:
        """Trip (latched) if a timeout is exceeded; returns the trip reason or None."""
        now = self.clock() if now is None else now
        with self._lock:
            if self.reason is not None:
                return self.reason
            reason = None
            if self.last_command_t is not None and now - self.last_command_t > self.cfg.command_timeout_s:
                reason = (f"command timeout: no motor command for {1e3 * (now - self.last_command_t):.0f} ms "
                          f"(limit {1e3 * self.cfg.command_timeout_s:.0f} ms)")
            elif self.last_state_t is not None and now - self.last_state_t > self.cfg.state_timeout_s:
                reason = (f"state timeout: no valid rt/lowstate for {1e3 * (now - self.last_state_t):.0f} ms "
                          f"(limit {1e3 * self.cfg.state_timeout_s:.0f} ms)")
            if reason is not None:
                self.reason, self.tripped_at = reason, now
            return self.reason

    def rearm(self) -> None:
        """Clear a trip; the command timeout restarts at the next command."""
        with self._lock:
            self.reason = None
            self.tripped_at = None
            self.last_command_t = None


class EStop:
    """A latched emergency stop. Thread-safe; ``trigger`` may be called from a signal handler."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason: str | None = None

    def trigger(self, reason: str = "e-stop") -> None:
        if not self._event.is_set():
            self.reason = reason
        self._event.set()

    @property
    def active(self) -> bool:
        return self._event.is_set()

    def release(self) -> None:
        self.reason = None
        self._event.clear()
