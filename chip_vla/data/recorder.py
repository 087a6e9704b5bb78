"""Record episodes from any frame source into a LeRobot v3.0 dataset, one committed episode at a time.

The dataset is written by LeRobot 0.6.1's own ``LeRobotDataset.create / resume / add_frame /
save_episode / finalize``. LeRobot keeps its parquet writers open across episodes and writes
the parquet footers only in ``finalize()``, and it rewrites ``info.json`` before the episode's
metadata is flushed, so a process killed mid-recording leaves an unreadable dataset. This
module therefore runs **one LeRobot write session per episode**: ``resume()`` → frames →
``save_episode()`` → ``finalize()``. Each session writes its own data, video and episode-meta
files (LeRobot starts new files on resume), and the episode is committed by atomically
replacing ``meta/chip_vla.json`` (:mod:`chip_vla.data.meta`), which records the episode's
files and a copy of LeRobot's metadata (:mod:`chip_vla.data.commit`). On ``resume=True``,
:func:`~chip_vla.data.commit.repair` deletes whatever an interrupted session left (uncommitted
files, staging images, temp videos) and restores the committed metadata, so a kill loses at
most the episode in progress.

The writer is :class:`~chip_vla.data.dataset_recorder.DatasetRecorder`; its configuration
:class:`~chip_vla.data.recorder_config.RecorderConfig` (lossless video by default).

Cost of that choice (measured, docs/data.md): ~0.3 s per episode to re-open the metadata
(LeRobot re-reads ``meta/episodes``; the recorder merges those files after each commit so this
stays constant), and one parquet + one mp4 per camera per episode (like LeRobot v2.1).

A source is a callable ``source(spec) -> generator`` that yields :class:`Frame` s (or dicts with
the same field names) and *returns* an :class:`EpisodeResult` (or a bool success)::

    def my_source(spec: EpisodeSpec):
        env.reset(seed=spec.seed)
        while not env.done:
            yield Frame(left=..., right=..., state=..., action=..., contact_force=..., assists=...)
        return EpisodeResult(success=env.success, info={"time_s": env.time})

    record_episodes(my_source, "runs/wipe", n=400, config=RecorderConfig(task_id="wipe_whiteboard",
                    instruction="wipe the whiteboard", cameras=stereo_pair(96, 96)))
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from chip_vla.data.commit import repair
from chip_vla.data.dataset_recorder import DatasetRecorder
from chip_vla.data.errors import DataError
from chip_vla.data.meta import EpisodeRecord
from chip_vla.data.pool import EpisodePool, PoolOutcome, ProcessPool
from chip_vla.data.recorder_config import RecorderConfig, RecordSummary, check_encodable
from chip_vla.data.source import EpisodeResult, EpisodeSource, EpisodeSpec, Frame, as_frame

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- batch API
def _collect_episode(source: EpisodeSource, spec: EpisodeSpec) -> tuple[EpisodeSpec, list[Frame], Any]:
    """Worker side of record_episodes(workers > 1): run the whole episode, return its frames."""
    gen = source(spec)
    frames: list[Frame] = []
    while True:
        try:
            frames.append(as_frame(next(gen)))
        except StopIteration as stop:
            return spec, frames, stop.value


def _replay(frames: list[Frame], value: Any) -> Iterator[Frame]:
    yield from frames
    return value


def record_episodes(source: EpisodeSource, out: Path | str, n: int, config: RecorderConfig | None = None, *,
                    resume: bool = False, workers: int = 1, executor: EpisodePool | None = None,
                    on_episode: Callable[[EpisodeSpec, EpisodeResult, EpisodeRecord | None], None] | None = None,
                    ) -> RecordSummary:
    """Record until the dataset at ``out`` holds ``n`` episodes (counting those already there on resume).

    source: ``source(spec)`` -> generator of frames returning an EpisodeResult / bool (see module doc).
    workers: > 1 runs sources in that many processes (``source`` must be picklable: a module-level
        function or a dataclass instance); the main process encodes and writes them in attempt
        order (the dataset equals the one-worker run's). An interruption then loses the episodes in
        flight and those finished but waiting for an earlier one (at most 2 × ``workers``).
    executor: where the sources run when ``workers > 1`` (default: a local spawned pool);
        ``chip_vla.runtime.executor.LocalExecutor`` / ``RayExecutor`` retry an episode whose worker
        died (then it is a failed attempt with ``failure_mode`` ``worker_lost``).
    on_episode: called after each attempt with the record (None when the attempt was dropped).
    """
    cfg = config or RecorderConfig()
    if n < 0 or workers < 1:
        raise ValueError(f"n must be >= 0 and workers >= 1, got n={n}, workers={workers}")
    t0 = time.perf_counter()
    rec = DatasetRecorder(out, cfg, resume=resume)
    start_eps = rec.num_episodes
    max_attempts = cfg.max_attempts if cfg.max_attempts is not None else max(3 * n, 1)
    attempts = dropped = frames = 0

    def keep(res: EpisodeResult) -> bool:
        return cfg.keep_failures or res.success

    def done() -> bool:
        return rec.num_episodes >= n or attempts >= max_attempts

    def after(spec: EpisodeSpec, r: EpisodeRecord | None, res: EpisodeResult) -> None:
        nonlocal attempts, dropped, frames
        attempts += 1
        dropped += r is None
        frames += r.length if r is not None else 0
        if on_episode is not None:
            on_episode(spec, res, r)

    try:
        if workers == 1 and executor is None:
            while not done():
                spec = rec.next_spec
                r, res = rec.record(source(spec), spec, keep)
                after(spec, r, res)
        else:
            _record_parallel(rec, source, workers, keep, done, after, executor)
    finally:
        rec.close()
    if rec.num_episodes < n:
        log.warning("%s: only %d of %d episodes after %d attempts", out, rec.num_episodes, n, attempts)
    return RecordSummary(root=rec.root, episodes=rec.num_episodes, written=rec.num_episodes - start_eps,
                         attempts=attempts, failures_dropped=dropped, frames_written=frames,
                         elapsed_s=time.perf_counter() - t0, repaired=tuple(rec.repaired))


def _record_parallel(rec: DatasetRecorder, source: EpisodeSource, workers: int,
                     keep: Callable[[EpisodeResult], bool], done: Callable[[], bool],
                     after: Callable[[EpisodeSpec, EpisodeRecord | None, EpisodeResult], None],
                     executor: EpisodePool | None = None) -> None:
    pool = executor if executor is not None else ProcessPool(workers)
    next_attempt = rec.meta.next_attempt
    next_to_write = next_attempt  # results are written in attempt order, whatever order they finish in,
    pending: dict[int, PoolOutcome] = {}  # so the dataset equals the one-worker run's (same seeds, same order)

    def submit() -> None:
        nonlocal next_attempt
        spec = EpisodeSpec(index=-1, attempt=next_attempt, seed=rec.config.seed + next_attempt)
        next_attempt += 1
        pool.submit(spec.attempt, _collect_task, (source, spec))

    def write(o: PoolOutcome) -> None:
        if o.lost:  # its worker died on every attempt: a failed attempt, the next seed is tried
            spec = EpisodeSpec(index=rec.num_episodes, attempt=o.key, seed=rec.config.seed + o.key)
            after(spec, None, EpisodeResult(success=False, info={"failure_mode": "worker_lost",
                                                                 "reason": o.reason, "attempts": o.attempts}))
        else:
            wspec, frames, value = o.value
            spec = EpisodeSpec(index=rec.num_episodes, attempt=wspec.attempt, seed=wspec.seed)
            r, res = rec.record(_replay(frames, value), spec, keep)
            after(spec, r, res)

    def top_up() -> None:  # keep the workers busy, holding at most `slots` finished-but-unwritten episodes
        while not done() and pool.in_flight() < pool.slots and len(pending) < pool.slots:
            submit()

    try:
        top_up()
        while pool.in_flight():
            o = pool.wait_one()
            if done():
                continue
            pending[o.key] = o
            while next_to_write in pending and not done():
                write(pending.pop(next_to_write))
                next_to_write += 1
            top_up()
    finally:
        pool.close()


def _collect_task(arg: tuple[EpisodeSource, EpisodeSpec]) -> tuple[EpisodeSpec, list[Frame], Any]:
    return _collect_episode(*arg)


__all__ = [
    "DataError", "DatasetRecorder", "EpisodeResult", "EpisodeSource", "EpisodeSpec", "Frame",
    "RecordSummary", "RecorderConfig", "as_frame", "check_encodable", "record_episodes", "repair",
]
