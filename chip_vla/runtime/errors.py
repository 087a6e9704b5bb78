"""The runtime's error root (controllers, sim, robot, serving, rollout)."""

from __future__ import annotations

from chip_vla.errors import ChipVlaError


class ChipRuntimeError(ChipVlaError):
    """Root of the errors of :mod:`chip_vla.runtime` (named so that it does not shadow the builtin ``RuntimeError``)."""
