"""Typed evaluation results (frozen dataclasses) and their ``eval_info.json`` form (LeRobot's shape).

``eval_info.json``: ``per_episode`` — one entry per trial with LeRobot's ``episode_ix``, ``seed``,
``success``, ``sum_reward``, ``max_reward`` plus chip_vla's ``time_s``, ``failure_mode``, ``reason``,
``peak_contact_force_n`` / ``mean_contact_force_n`` (left, right) …; ``aggregated`` — LeRobot's
``pc_success``, ``avg_sum_reward``, ``avg_max_reward``, ``eval_s``, ``eval_ep_s`` plus ``n_episodes``,
the Wilson 95 % interval of the success rate, failure-mode counts; and ``assists`` — the sim
shortcuts that were on. The reward of a step is the task progress in [0, 1] (fraction of ink erased;
box: 0.5 lifted, 0.75 over the table, 1 placed and released), so ``max_reward`` is the best progress.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

# Fields that depend on the machine, not on the seed (excluded from reproducibility comparisons).
TIMING_FIELDS = ("wall_s", "video", "rrd", "policy_latency_ms")


@dataclass(frozen=True)
class EpisodeResult:
    episode_ix: int
    seed: int
    success: bool
    sum_reward: float
    max_reward: float
    time_s: float  # simulated time at the end of the trial (= time to success when successful) [s]
    failure_mode: str | None
    reason: str | None  # details of a failure (bad action, divergence, exception)
    peak_contact_force_n: tuple[float, float]  # (left, right): max over control steps [N]
    mean_contact_force_n: tuple[float, float]  # (left, right): mean over the steps in contact (> 0.1 N) [N]
    ink_total: int = 0
    ink_left: int = 0
    ink_visibility: dict | None = None  # at a timeout with ink left: cells visible / occluded / out of view
    grasp_events: tuple[dict, ...] = ()  # weld grasp / release / break (time, hand, object, force)
    base_assist_active_s: float = 0.0  # simulated time the base assist was engaged [s]
    layout: dict = field(default_factory=dict)  # the seeded scene (sizes, masses, start pose)
    wall_s: float = 0.0
    video: str | None = None
    rrd: str | None = None  # rerun recording of the trial (targets, compliance, contact forces)
    policy: dict | None = None  # learned policies: queries, rejected / failed predictions, chunk options
    policy_latency_ms: dict | None = None  # learned policies: query latency p50 / p95 / max [ms]

    def comparable(self) -> dict:
        """Everything but the timing fields: equal for the same seed on any worker."""
        d = asdict(self)
        for k in TIMING_FIELDS:
            d.pop(k)
        return d


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (as fractions)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Aggregated:
    pc_success: float  # [%]
    avg_sum_reward: float
    avg_max_reward: float
    eval_s: float  # wall time of the whole evaluation [s]
    eval_ep_s: float  # wall time per episode [s]
    n_episodes: int
    n_success: int
    pc_success_ci95: tuple[float, float]  # Wilson 95 % interval [%]
    mean_success_time_s: float | None  # mean simulated time to success [s]
    failure_modes: dict[str, int]
    peak_contact_force_n: tuple[float, float]  # (left, right): max over the episodes [N]

    @classmethod
    def of(cls, eps: list[EpisodeResult], eval_s: float) -> Aggregated:
        n = len(eps)
        k = sum(e.success for e in eps)
        lo, hi = wilson_interval(k, n)
        times = [e.time_s for e in eps if e.success]
        modes = Counter(e.failure_mode for e in eps if not e.success)
        peak = tuple(max((e.peak_contact_force_n[i] for e in eps), default=0.0) for i in (0, 1))
        return cls(pc_success=100.0 * k / max(n, 1), avg_sum_reward=_mean([e.sum_reward for e in eps]),
                   avg_max_reward=_mean([e.max_reward for e in eps]), eval_s=eval_s, eval_ep_s=eval_s / max(n, 1),
                   n_episodes=n, n_success=k, pc_success_ci95=(100.0 * lo, 100.0 * hi),
                   mean_success_time_s=_mean(times) if times else None,
                   failure_modes={str(m): c for m, c in sorted(modes.items(), key=lambda x: str(x[0]))},
                   peak_contact_force_n=peak)  # type: ignore[arg-type]


def _mean(x: list[float]) -> float:
    return float(sum(x) / len(x)) if x else 0.0


@dataclass(frozen=True)
class EvalInfo:
    task: str
    instruction: str
    policy: str
    seed: int  # seed of the first trial; trial i uses seed + i
    time_limit_s: float
    assists: dict  # the sim shortcuts that were on
    controller: dict  # the controller backend ("model" or "learned:<onnx>") and the task's controller options
    per_episode: tuple[EpisodeResult, ...]
    aggregated: Aggregated
    # where the trials ran: executor ('local' | 'ray'), workers, retries (resubmissions after a worker
    # died), attempts {episode_ix: n} of the retried trials, worker_lost [episode_ix, ...]
    execution: dict | None = None
    # chip_vla.provenance.record: git commit + dirty, constraints.txt hash, assists, the checkpoint and the
    # provenance it was trained with (its datasets' fingerprints)
    provenance: dict | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["per_episode"] = [asdict(e) for e in self.per_episode]
        d["video_paths"] = [e.video for e in self.per_episode if e.video]
        return d

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, default=_json_default) + "\n", encoding="utf-8")
        tmp.replace(path)
        return path


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
