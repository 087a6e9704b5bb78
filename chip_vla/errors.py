"""The one error root of chip_vla: a CLI catches :class:`ChipVlaError` and prints one clear line.

Each package has its own root below it (``DataError``, ``ModelError``, ``ChipRuntimeError``,
``TaskError``, ``TeleopError``, ``ChipError``); concrete errors also keep the builtin base they had
(``ValueError`` for bad input, ``RuntimeError`` for a failed operation) so ``except ValueError`` still works.
"""

from __future__ import annotations


class ChipVlaError(Exception):
    """Root of every error chip_vla raises on purpose (bad input, missing file, failed run)."""
