"""Checks of per-episode arrays, shared by the recorder, the readers and ingest.

Each check raises one :class:`~chip_vla.data.errors.DataError` subclass naming the file, the
field (with the element name where there is one) and what was expected.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.errors import (
    NonFiniteError,
    RangeError,
    TimestampError,
)

_RANGE_TOL = 1e-6


def frame_label(row: int, episode: int | None = None) -> str:
    """``row 5``, or ``episode 3 frame 5`` when the array is one episode (row = frame index in it)."""
    return f"row {row}" if episode is None else f"episode {episode} frame {row}"


def _elem(names: Sequence[str] | None, col: int) -> str:
    return f" ({names[col]})" if names is not None and col < len(names) else ""


def check_finite(arr: np.ndarray, file: str | Path, field: str, names: Sequence[str] | None = None,
                 row_offset: int = 0, episode: int | None = None) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad.reshape(len(arr), -1))[0]
        raise NonFiniteError(file, field, f"{frame_label(int(r) + row_offset, episode)} col {int(c)}{_elem(names, int(c))} is "
                             f"{arr.reshape(len(arr), -1)[r, c]}", "finite numbers (no NaN/inf)")


def check_action_ranges(action: np.ndarray, file: str | Path, field: str = C.ACTION, row_offset: int = 0,
                        episode: int | None = None) -> None:
    """Compliance in [0, 0.05] m/N and hand closure in [0, 1] (physical ranges of DESIGN.md)."""
    checks = ((layout.ACTION_COMPLIANCE, layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX, "a compliance 1/k in "
               f"[{layout.COMPLIANCE_MIN}, {layout.COMPLIANCE_MAX}] m/N"),
              (layout.ACTION_HANDS, 0.0, 1.0, "a hand closure in [0, 1]"))
    for sl, lo, hi, what in checks:
        block = action[:, sl]
        bad = (block < lo - _RANGE_TOL) | (block > hi + _RANGE_TOL)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            col = sl.start + int(c)
            raise RangeError(file, field, f"{frame_label(int(r) + row_offset, episode)} col {col} ({layout.ACTION_NAMES[col]}) = "
                             f"{block[r, c]:.6g}", what)


def check_timestamps(ts: np.ndarray, fps: float, file: str | Path, tol_s: float = 1e-3,
                     field: str = "timestamp", episode: int | None = None) -> None:
    """Strictly increasing, and on the 1/fps grid relative to the first (within ``tol_s``)."""
    ts = np.asarray(ts, dtype=np.float64).reshape(-1)
    if len(ts) < 2:
        return
    d = np.diff(ts)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise TimestampError(file, field, f"not strictly increasing at {frame_label(i + 1, episode)} ({ts[i]:.6f} -> {ts[i + 1]:.6f})",
                             "strictly increasing timestamps")
    grid = ts[0] + np.arange(len(ts)) / fps
    off = np.abs(ts - grid)
    if np.any(off > tol_s):
        i = int(np.argmax(off > tol_s))
        raise TimestampError(file, field, f"{frame_label(i, episode)} is {ts[i]:.6f} s, {off[i] * 1e3:.2f} ms off the {fps} fps grid",
                             f"timestamps k/{fps} s (tolerance {tol_s * 1e3:g} ms)")
