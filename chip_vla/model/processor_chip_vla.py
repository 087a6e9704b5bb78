"""Normalisation in and out of the chip_vla policy.

* State and action are mapped per dimension from the dataset's ``[low, high]`` to ``[-1, 1]``
  (``y = (x - c) / h`` with centre ``c = (high + low) / 2`` and half-range ``h = (high - low) / 2``;
  a dimension with ``h < 1e-6`` is constant in the data and maps to 0, and an action dimension
  constant in the data decodes to that constant whatever the network outputs: without that, the
  flow's residual noise on a constant dimension came out at full unit scale — base velocity
  commands of ±0.16 m/s and a pelvis height of 0.70–0.83 m on a task that never walks, and the
  robot fell in 3 of 4 trials of the first ``make demo``).
* State only: a half-range below ``state_min_half_range`` (config, 0.01 m | rad) is raised to it,
  and the normalised state is clipped to ``±state_clip`` (config, 3): a near-constant dimension
  (head height, half-range 3e-6 m in ``hold_and_wipe``) made a 1 mm drift hundreds of units.
* Action frame (config ``relative_positions``): the position targets of the named points are
  normalised and predicted as ``target - measured`` (the measured position in the observation's
  state, the same for every step of the chunk), and decoding adds the measured position back; the
  action ranges of those dimensions are then the ranges of the differences
  (:func:`chip_vla.train.data_bridge.relative_action_ranges`).
* Outputs are un-normalised, each rot6d block is re-orthonormalised by Gram–Schmidt (first two
  **rows** of R, as :mod:`chip_vla.rotations`), compliance is clamped to
  ``[COMPLIANCE_MIN, COMPLIANCE_MAX]`` m/N and hand closure to ``[0, 1]``.

All of it is torch, so the same code runs in the policy and inside the exported ONNX graph.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from chip_vla.layout import (
    ACTION_COMPLIANCE,
    ACTION_DIM,
    ACTION_FIELDS,
    ACTION_HANDS,
    COMPLIANCE_MAX,
    COMPLIANCE_MIN,
    STATE_DIM,
    STATE_POSES,
    pose_slice,
)
from chip_vla.model.errors import CheckpointError, DatasetMismatchError

_MIN_HALF_RANGE = 1e-6
ROT6D_SLICES: tuple[slice, ...] = tuple(f.slice for f in ACTION_FIELDS if f.name.endswith(".rot6d"))


@dataclass(frozen=True)
class NormStats:
    """Per-dimension ranges of state (58) and action (35) used for normalisation."""

    state_low: np.ndarray
    state_high: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray

    def validate(self, source: str) -> NormStats:
        """Raise naming ``source`` and the field when a range has the wrong size or is not finite."""
        for name, dim in (("state_low", STATE_DIM), ("state_high", STATE_DIM),
                          ("action_low", ACTION_DIM), ("action_high", ACTION_DIM)):
            v = getattr(self, name)
            if v.shape != (dim,):
                raise DatasetMismatchError(f"{source}: normalisation field {name} has shape {v.shape}, "
                                           f"expected ({dim},)")
            if not np.all(np.isfinite(v)):
                raise DatasetMismatchError(f"{source}: normalisation field {name} has non-finite values")
        for kind in ("state", "action"):
            lo, hi = getattr(self, f"{kind}_low"), getattr(self, f"{kind}_high")
            if np.any(hi < lo):
                i = int(np.argmax(hi < lo))
                raise DatasetMismatchError(f"{source}: {kind}_high[{i}]={hi[i]} < {kind}_low[{i}]={lo[i]}")
        return self

    @classmethod
    def from_dataset_stats(cls, stats: Any, source: str = "dataset stats") -> NormStats:
        """From chip_vla.data's ``DatasetStats`` (``.state.low/.high``, ``.action.low/.high``)."""
        try:
            arrays = [np.asarray(getattr(getattr(stats, k), b), dtype=np.float64)
                      for k in ("state", "action") for b in ("low", "high")]
        except AttributeError as e:
            raise DatasetMismatchError(f"{source}: expected state/action low/high statistics ({e})") from None
        return cls(*arrays).validate(source)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in ("state_low", "state_high", "action_low", "action_high")}

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str) -> NormStats:
        try:
            arrays = [np.asarray(d[k], dtype=np.float64)
                      for k in ("state_low", "state_high", "action_low", "action_high")]
        except KeyError as e:
            raise CheckpointError(f"{source}: missing field {e.args[0]}") from None
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{source}: fields must be lists of numbers ({e})") from None
        try:
            return cls(*arrays).validate(source)
        except DatasetMismatchError as e:
            raise CheckpointError(str(e)) from None

    @classmethod
    def load(cls, path: Path) -> NormStats:
        try:
            d = json.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as e:
            raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise CheckpointError(f"{path}: corrupt or truncated JSON ({e})") from None
        return cls.from_dict(d, str(path))


def gram_schmidt_rot6d(x: Tensor) -> Tensor:
    """(..., 6) two rows of R -> (..., 6) the same rows orthonormalised (Gram–Schmidt)."""
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = a1 / torch.sqrt((a1 * a1).sum(-1, keepdim=True)).clamp_min(1e-8)
    a2p = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2p / torch.sqrt((a2p * a2p).sum(-1, keepdim=True)).clamp_min(1e-8)
    return torch.cat([b1, b2], dim=-1)


class ChipVLAProcessor(nn.Module):
    """Holds the normalisation ranges as buffers (so they move with the model and export to ONNX)."""

    def __init__(self, stats: NormStats, state_clip: float = 0.0, state_min_half_range: float = _MIN_HALF_RANGE,
                 relative_positions: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.stats = stats
        self.state_clip = float(state_clip)
        self.relative_positions = tuple(relative_positions)
        # (58, 35) selection: state @ M puts each relative point's measured position on its target's dims
        self.register_buffer("state_to_action", relative_selection(self.relative_positions), persistent=False)
        for kind in ("state", "action"):
            lo = torch.as_tensor(getattr(stats, f"{kind}_low"), dtype=torch.float32)
            hi = torch.as_tensor(getattr(stats, f"{kind}_high"), dtype=torch.float32)
            half = (hi - lo) / 2
            if kind == "state":  # a near-constant state dimension gets the floor (1 mm drift != 300 units)
                half = torch.where(half < _MIN_HALF_RANGE, half, half.clamp_min(state_min_half_range))
            self.register_buffer(f"{kind}_center", (hi + lo) / 2, persistent=False)
            self.register_buffer(f"{kind}_half", torch.where(half < _MIN_HALF_RANGE, torch.ones_like(half), half),
                                 persistent=False)
        half = (torch.as_tensor(stats.action_high, dtype=torch.float32)
                - torch.as_tensor(stats.action_low, dtype=torch.float32)) / 2
        self.register_buffer("action_scale", torch.where(half < _MIN_HALF_RANGE, torch.zeros_like(half), half),
                             persistent=False)  # decoding: constant dimensions stay at their constant

    def normalize_state(self, state: Tensor) -> Tensor:
        """(..., 58) physical -> normalised, clipped to [-state_clip, state_clip] when state_clip > 0."""
        y = (state - self.state_center) / self.state_half
        return y.clamp(-self.state_clip, self.state_clip) if self.state_clip > 0 else y

    def action_offset(self, state: Tensor | None) -> Tensor | None:
        """(B, 1, 35) measured positions on the relative dimensions (zeros elsewhere); None when all absolute."""
        if not self.relative_positions:
            return None
        if state is None:
            raise DatasetMismatchError(f"relative_positions={self.relative_positions}: encoding or decoding an "
                                       "action needs the observation's state (the measured positions)")
        return (state @ self.state_to_action).unsqueeze(-2)

    def normalize_action(self, action: Tensor, state: Tensor | None = None) -> Tensor:
        """Physical action (B, H, 35) -> normalised; ``state`` (B, 58) is needed with relative_positions."""
        off = self.action_offset(state)
        if off is not None:
            action = action - off
        return (action - self.action_center) / self.action_half  # (B, H, 35)

    def unnormalize_action(self, action_n: Tensor, state: Tensor | None = None) -> Tensor:
        action = action_n * self.action_scale + self.action_center  # (B, H, 35)
        off = self.action_offset(state)
        return action if off is None else action + off

    def postprocess(self, action: Tensor) -> Tensor:
        """Physical action (B, H, 35): valid rotations, compliance and closure in range."""
        parts = []
        pos = 0
        for sl in ROT6D_SLICES:
            parts += [action[..., pos:sl.start], gram_schmidt_rot6d(action[..., sl])]
            pos = sl.stop
        parts += [action[..., pos:ACTION_COMPLIANCE.start],
                  action[..., ACTION_COMPLIANCE].clamp(COMPLIANCE_MIN, COMPLIANCE_MAX),
                  action[..., ACTION_HANDS].clamp(0.0, 1.0),
                  action[..., ACTION_HANDS.stop:]]
        return torch.cat(parts, dim=-1)

    def decode(self, action_n: Tensor, state: Tensor | None = None) -> Tensor:
        """Normalised network output -> physical action; ``state`` (B, 58) is needed with relative_positions."""
        return self.postprocess(self.unnormalize_action(action_n, state))


def relative_selection(points: tuple[str, ...]) -> Tensor:
    """(58, 35) 0/1 matrix taking each point's measured position (state) to its position target (action)."""
    m = torch.zeros(STATE_DIM, ACTION_DIM)
    for p in points:
        a, s = pose_slice(p), pose_slice(p, STATE_POSES.start)
        for i in range(3):
            m[s.start + i, a.start + i] = 1.0
    return m
