"""Errors of chip_vla.teleop: one root, one small subclass per kind of bad input."""

from __future__ import annotations

from chip_vla.errors import ChipVlaError


class TeleopError(ChipVlaError):
    """Root of all chip_vla.teleop errors."""


class UnknownKeyError(TeleopError, KeyError):
    """A key that is not in the key map (the session shows the message and ignores the key)."""

    def __init__(self, key: str, valid: list[str]) -> None:
        self.key = key
        self.valid = valid
        super().__init__(key)

    def __str__(self) -> str:
        return f"unknown key {self.key!r} (ignored); keys are: {' '.join(self.valid)} (press ? for the key map)"


class MessageError(TeleopError, ValueError):
    """A malformed stream message (wrong size, NaN, non-unit quaternion, unknown mode, ...).

    field: the message field at fault ('' when the message as a whole is); problem / expected: what
    was wrong and what a valid message holds.
    """

    def __init__(self, field: str, problem: str, expected: str) -> None:
        self.field = field
        self.problem = problem
        self.expected = expected
        where = f"field {field!r}" if field else "message"
        super().__init__(f"stream message dropped: {where} {problem}; expected {expected}")


class RecordTargetError(TeleopError):
    """The recording folder cannot be used (it holds another dataset or other files); nothing was written."""


class TerminalError(TeleopError):
    """Keyboard teleop needs a terminal on its input."""
