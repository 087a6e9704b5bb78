"""Errors raised by chip_vla.model: one root, one small subclass per kind of bad input.

Every message names the file (or dataset directory) and the field at fault, so a user can fix
it without reading a traceback.
"""

from __future__ import annotations

from chip_vla.errors import ChipVlaError


class ModelError(ChipVlaError):
    """Root of the errors chip_vla.model raises for user or runtime input."""


class ConfigError(ModelError, ValueError):
    """A config value (or config file) is invalid: unknown field, bad value, incompatible sizes."""


class DatasetMismatchError(ModelError, ValueError):
    """A dataset's features (cameras, image size, state/action size) do not match the config."""


class CheckpointError(ModelError):
    """A checkpoint directory is missing, corrupt, truncated, or does not fit its config."""


class UnknownInstructionError(ModelError, KeyError):
    """An instruction the policy has no embedding for (and no text encoder to compute one)."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class OutputExistsError(ModelError):
    """A run directory already holds a run and neither --resume nor a new --out was given."""
