"""The one stepping loop from the policy rate (20 Hz) to the control rate, for the sim and the robot alike."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

from chip_vla.constants import FPS
from chip_vla.runtime.control.types import ControlInput, blend


class ControlLoop(Protocol):
    """Anything that runs one control period per ``step`` (the sim loop, the robot session's paced loop)."""

    @property
    def control_dt(self) -> float: ...

    def step(self, cmd: ControlInput) -> None: ...


def control_periods(control_dt: float, fps: float = FPS) -> int:
    """Control periods per policy step (5 for a 100 Hz controller under a 20 Hz policy)."""
    return max(1, int(round(1.0 / (fps * control_dt))))


def run_policy_step(loop: ControlLoop, prev: ControlInput, cmd: ControlInput, fps: float = FPS) -> Iterator[int]:
    """Run the control periods of one policy step, the 3-point targets interpolated from ``prev`` to ``cmd``
    (compliance, closure and base commands are ``cmd``'s from the first period); yields the period index
    (1..n) after each, so the caller can update what it tracks per period and stop early."""
    n = control_periods(loop.control_dt, fps)
    v0, v1 = prev.targets.to_vector(), cmd.targets.to_vector()  # the two ends, encoded once per policy step
    for i in range(1, n + 1):
        loop.step(blend(prev, cmd, i / n, v0, v1))
        yield i
