"""Normalisation statistics of state (58) and action (35), saved with the dataset.

Convention: a policy maps each dimension from ``[low, high]`` to ``[-1, 1]``
(``y = (x - c) / h`` with ``c = (high + low) / 2``, ``h = (high - low) / 2``; a dimension with
``h < 1e-6`` is constant in the data and maps to ``x - c``). ``low``/``high`` are the 1st/99th
percentiles by default (``mode="quantile"``) or the min/max (``mode="minmax"``), except for
dimensions with a fixed physical range, which are never estimated from data:

* rot6d (action 3:9, 12:18, 21:27; state 32:38, 41:47, 50:56): ``[-1, 1]``, so they pass
  through unnormalised (they are entries of a rotation matrix);
* compliance (action 27:29): ``[0, 0.05]`` m/N (``layout.COMPLIANCE_MIN/MAX``);
* hand closure (action 29:31) and grasp state (state 56:58): ``[0, 1]``.

``mean``/``std``/``min``/``max``/``q01``/``q99`` are kept for reporting. The file is
``meta/chip_vla_stats.json`` inside the dataset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.atomic import write_json_atomic
from chip_vla.data.errors import FormatError
from chip_vla.data.meta import STATS_PATH

Mode = Literal["quantile", "minmax"]
_MIN_HALF = 1e-6


def _rot6d_slices(fields: tuple[layout.Field, ...]) -> list[slice]:
    return [f.slice for f in fields if f.name.endswith(".rot6d")]


FIXED_ACTION_RANGES: tuple[tuple[slice, float, float], ...] = (
    *((s, -1.0, 1.0) for s in _rot6d_slices(layout.ACTION_FIELDS)),
    (layout.ACTION_COMPLIANCE, layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX),
    (layout.ACTION_HANDS, 0.0, 1.0),
)
FIXED_STATE_RANGES: tuple[tuple[slice, float, float], ...] = (
    *((s, -1.0, 1.0) for s in _rot6d_slices(layout.STATE_FIELDS)),
    (layout.STATE_GRASP, 0.0, 1.0),
)


@dataclass(frozen=True, eq=False)
class FeatureStats:
    """Per-dimension statistics of one vector feature (arrays of shape (D,))."""

    low: np.ndarray  # normalisation range, maps to -1
    high: np.ndarray  # maps to +1
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    q01: np.ndarray
    q99: np.ndarray
    count: int  # frames

    _ARRAYS = ("low", "high", "mean", "std", "min", "max", "q01", "q99")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {k: np.asarray(getattr(self, k), dtype=np.float64).tolist() for k in self._ARRAYS}
        d["count"] = int(self.count)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], dim: int, file: str, field: str) -> FeatureStats:
        try:
            arrays = {k: np.asarray(d[k], dtype=np.float64) for k in cls._ARRAYS}
            count = int(d["count"])
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(file, field, f"unreadable statistics ({e})",
                              f"keys {', '.join(cls._ARRAYS)}, count with {dim} numbers each") from None
        for k, a in arrays.items():
            if a.shape != (dim,) or not np.all(np.isfinite(a)):
                raise FormatError(file, f"{field}.{k}", f"has shape {a.shape} or non-finite values",
                                  f"{dim} finite numbers")
        return cls(**arrays, count=count)


@dataclass(frozen=True, eq=False)
class DatasetStats:
    """Statistics of ``observation.state`` and ``action`` (see the module doc for the convention)."""

    state: FeatureStats
    action: FeatureStats
    mode: Mode = "quantile"
    num_episodes: int = 0

    # flat aliases
    @property
    def state_low(self) -> np.ndarray:
        return self.state.low

    @property
    def state_high(self) -> np.ndarray:
        return self.state.high

    @property
    def action_low(self) -> np.ndarray:
        return self.action.low

    @property
    def action_high(self) -> np.ndarray:
        return self.action.high

    def normalize(self, kind: Literal["state", "action"], x: np.ndarray) -> np.ndarray:
        """Map raw values (..., D) to the policy's [-1, 1] convention (numpy)."""
        f: FeatureStats = getattr(self, kind)
        c = (f.high + f.low) / 2
        h = (f.high - f.low) / 2
        return (np.asarray(x) - c) / np.where(h < _MIN_HALF, 1.0, h)

    def unnormalize(self, kind: Literal["state", "action"], y: np.ndarray) -> np.ndarray:
        f: FeatureStats = getattr(self, kind)
        c = (f.high + f.low) / 2
        h = (f.high - f.low) / 2
        return np.asarray(y) * np.where(h < _MIN_HALF, 1.0, h) + c

    def to_dict(self) -> dict[str, Any]:
        return {"format": "chip_vla_stats/1", "mode": self.mode, "num_episodes": self.num_episodes,
                "state_names": list(layout.STATE_NAMES), "action_names": list(layout.ACTION_NAMES),
                "state": self.state.to_dict(), "action": self.action.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], file: str = "<dict>") -> DatasetStats:
        mode = d.get("mode", "quantile")
        if mode not in ("quantile", "minmax"):
            raise FormatError(file, "mode", f"is {mode!r}", "'quantile' or 'minmax'")
        if "state" not in d or "action" not in d:
            raise FormatError(file, "state" if "state" not in d else "action", "missing",
                              "both 'state' and 'action' statistics")
        return cls(state=FeatureStats.from_dict(d["state"], layout.STATE_DIM, file, "state"),
                   action=FeatureStats.from_dict(d["action"], layout.ACTION_DIM, file, "action"),
                   mode=mode, num_episodes=int(d.get("num_episodes", 0)))

    def save(self, path: Path | str) -> None:
        write_json_atomic(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: Path | str) -> DatasetStats:
        path = Path(path)
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise FormatError(path, "", f"cannot read statistics ({e})", "a JSON file written by DatasetStats.save") from None
        return cls.from_dict(d, str(path))


def feature_stats(x: np.ndarray, mode: Mode, fixed: tuple[tuple[slice, float, float], ...]) -> FeatureStats:
    """Statistics of samples ``x`` (N, D); ``fixed`` dims get their physical range as low/high."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"need samples of shape (N>0, D), got {x.shape}")
    q01, q99 = np.quantile(x, [0.01, 0.99], axis=0)
    mn, mx = x.min(axis=0), x.max(axis=0)
    low, high = (q01.copy(), q99.copy()) if mode == "quantile" else (mn.copy(), mx.copy())
    for sl, lo, hi in fixed:
        low[sl], high[sl] = lo, hi
    return FeatureStats(low=low, high=high, mean=x.mean(axis=0), std=x.std(axis=0), min=mn, max=mx,
                        q01=q01, q99=q99, count=len(x))


def compute_stats(state: np.ndarray, action: np.ndarray, mode: Mode = "quantile",
                  num_episodes: int = 0) -> DatasetStats:
    """From all frames' states (N, 58) and actions (N, 35)."""
    if mode not in ("quantile", "minmax"):
        raise ValueError(f"mode must be 'quantile' or 'minmax', got {mode!r}")
    return DatasetStats(state=feature_stats(state, mode, FIXED_STATE_RANGES),
                        action=feature_stats(action, mode, FIXED_ACTION_RANGES),
                        mode=mode, num_episodes=num_episodes)


def dataset_arrays(root: Path | str) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """All states (N, 58), actions (N, 35) and per-episode lengths of a chip_vla dataset."""
    from chip_vla.data.reader import open_dataset

    r = open_dataset(root)
    r.check_chip_schema()
    states, actions, lengths = [], [], []
    for ep in r.episodes:
        cols = r.read_columns(ep, [C.OBS_STATE, C.ACTION])
        states.append(cols[C.OBS_STATE])
        actions.append(cols[C.ACTION])
        lengths.append(ep.length)
    if not states:
        return np.zeros((0, layout.STATE_DIM)), np.zeros((0, layout.ACTION_DIM)), []
    return np.concatenate(states), np.concatenate(actions), lengths


def write_dataset_stats(root: Path | str, mode: Mode = "quantile") -> DatasetStats:
    """Compute the statistics of a chip_vla dataset and save them as ``meta/chip_vla_stats.json``."""
    state, action, lengths = dataset_arrays(root)
    stats = compute_stats(state, action, mode, num_episodes=len(lengths))
    stats.save(Path(root) / STATS_PATH)
    return stats
