"""Errors of the task layer: one root, small subclasses whose messages list the valid alternatives."""

from __future__ import annotations

from chip_vla.errors import ChipVlaError


class TaskError(ChipVlaError):
    """Root of every error raised by :mod:`chip_vla.tasks`."""


class UnknownTaskError(TaskError, KeyError):
    """A task id that has no file in the tasks directory."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class TaskFileError(TaskError, ValueError):
    """A task file that cannot be read: missing field, wrong type, empty range, unknown key."""

    def __init__(self, file: str, field: str, problem: str):
        self.file = file
        self.field = field
        self.problem = problem
        super().__init__(f"{file}: field {field!r}: {problem}")


class PolicyError(TaskError, ValueError):
    """A policy returned an unusable action (wrong length, NaN/inf); the trial fails with this reason."""
