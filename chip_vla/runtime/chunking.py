"""From 20 Hz action chunks to per-control-step actions: execution horizon, interpolation, ensembling.

A policy predicts ``H`` (16) actions at the dataset rate (20 Hz, one every 50 ms). The runner
queries it every ``n_action_steps`` (8) policy steps and executes the chunk in between;
:class:`ChunkExecutor` turns that into an action at any control time (100 Hz), linearly
interpolating between consecutive policy steps (rot6d is interpolated component-wise and
re-orthonormalised by the controller's Gram–Schmidt decode). Optional temporal ensembling
(ACT-style): every chunk that covers a policy step votes with weight ``exp(-k * age)``.

A stale or invalid prediction (wrong shape, NaN/inf, undecodable rot6d) is rejected: the executor
keeps the previous valid plan (and past its end, holds the last valid action) and counts it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from chip_vla.layout import ACTION_DIM, ACTION_POSES
from chip_vla.rotations import RotationError, rot6d_to_matrix

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChunkConfig:
    """How chunks are executed."""

    chunk: int = 16  # H: actions per prediction
    n_action_steps: int = 8  # policy steps executed before the next query
    policy_dt: float = 0.05  # spacing of the actions in a chunk [s] (20 Hz)
    interpolate: bool = True  # linear interpolation between policy steps (else zero-order hold)
    ensemble_k: float | None = None  # temporal ensembling weight exp(-k * age); None = off

    def __post_init__(self) -> None:
        if not 1 <= self.n_action_steps <= self.chunk:
            raise ValueError(f"ChunkConfig.n_action_steps must be in [1, chunk={self.chunk}], got {self.n_action_steps}")
        if self.policy_dt <= 0:
            raise ValueError(f"ChunkConfig.policy_dt must be > 0 s, got {self.policy_dt}")


def validate_chunk(chunk: np.ndarray, horizon: int) -> str | None:
    """None if the chunk is usable, else why not."""
    a = np.asarray(chunk)
    if a.shape != (horizon, ACTION_DIM):
        return f"chunk shape {a.shape}, expected ({horizon}, {ACTION_DIM})"
    if not np.all(np.isfinite(a)):
        return "chunk contains NaN/inf"
    rots = a[:, ACTION_POSES].reshape(horizon, 3, 9)[:, :, 3:9]
    try:
        rot6d_to_matrix(rots, strict=True)
    except RotationError as e:
        return f"chunk rot6d cannot be decoded: {e}"
    return None


class ChunkExecutor:
    """Keeps the current plan and answers "which action now?" at the control rate."""

    def __init__(self, config: ChunkConfig | None = None):
        self.cfg = config or ChunkConfig()
        self.reset()

    def reset(self) -> None:
        self._plans: list[tuple[float, np.ndarray]] = []  # (t0 of step 0, chunk (H, 35))
        self._next_query_t = 0.0
        self.last_action: np.ndarray | None = None
        self.rejected = 0
        self.rejections: list[str] = []

    @property
    def latest_chunk(self) -> np.ndarray | None:
        """The most recent accepted chunk (H, 35), or None before the first one."""
        return self._plans[-1][1] if self._plans else None

    def needs_query(self, t: float) -> bool:
        """True when the policy should be queried at control time ``t`` [s]."""
        return t >= self._next_query_t - 1e-9  # after a failed query (skip) too: one horizon later

    def push(self, chunk: np.ndarray, t0: float) -> bool:
        """Add a chunk predicted for policy steps starting at ``t0``; False if it was rejected."""
        c = self.cfg
        self._next_query_t = t0 + c.n_action_steps * c.policy_dt
        why = validate_chunk(chunk, c.chunk)
        if why is not None:
            self.rejected += 1
            self.rejections.append(f"t={t0:.2f}s: {why}")
            log.warning("policy prediction rejected at t=%.2f s: %s (holding the last valid targets)", t0, why)
            return False
        self._plans.append((t0, np.asarray(chunk, float).copy()))
        keep = 1 if c.ensemble_k is None else int(np.ceil(c.chunk / c.n_action_steps)) + 1
        self._plans = self._plans[-keep:]
        return True

    def skip(self, t0: float, why: str) -> None:
        """No prediction at ``t0`` (the policy failed or timed out): keep the plan, ask again after a horizon."""
        self._next_query_t = t0 + self.cfg.n_action_steps * self.cfg.policy_dt
        self.rejected += 1
        self.rejections.append(f"t={t0:.2f}s: {why}")
        log.warning("no policy prediction at t=%.2f s: %s (holding the last valid targets)", t0, why)

    def _value(self, t0: float, chunk: np.ndarray, t: float) -> np.ndarray | None:
        c = self.cfg
        u = (t - t0) / c.policy_dt
        if u < -1e-9 or u > c.chunk - 1 + 1e-9:
            return None
        i = int(np.floor(u + 1e-9))
        if not c.interpolate or i >= c.chunk - 1:
            return chunk[min(i, c.chunk - 1)]
        w = u - i
        return (1 - w) * chunk[i] + w * chunk[i + 1]

    def action(self, t: float) -> np.ndarray | None:
        """The 35-float action at control time ``t`` (None before the first valid chunk)."""
        c = self.cfg
        if not self._plans:
            return self.last_action
        if c.ensemble_k is None:
            t0, ch = self._plans[-1]
            v = self._value(t0, ch, t)
            if v is None:  # past the end of the plan: hold its last action
                v = ch[-1] if t > t0 else ch[0]
        else:
            vals, ws = [], []
            for age, (t0, ch) in enumerate(reversed(self._plans)):
                v = self._value(t0, ch, t)
                if v is not None:
                    vals.append(v)
                    ws.append(np.exp(-c.ensemble_k * age))
            if not vals:
                t0, ch = self._plans[-1]
                v = ch[-1]
            else:
                w = np.asarray(ws) / np.sum(ws)
                v = np.tensordot(w, np.asarray(vals), axes=1)
        self.last_action = np.asarray(v, float).copy()
        return self.last_action
