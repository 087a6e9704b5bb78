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

import contextlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data import features as F
from chip_vla.data.commit import (
    consolidate_episode_meta,
    metadata_snapshot,
    payload_files,
    remove_staging,
    repair,
)
from chip_vla.data.errors import (
    DataError,
    EmptyEpisodeError,
    OutputExistsError,
    ShapeError,
    VideoError,
)
from chip_vla.data.lerobot_v3 import quiet_datasets, scratch_datasets_cache
from chip_vla.data.meta import ChipMeta, EpisodeRecord, load_chip_meta, save_chip_meta
from chip_vla.data.source import EpisodeResult, EpisodeSource, EpisodeSpec, Frame, as_frame
from chip_vla.data.validate import check_action_ranges, check_finite

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class RecorderConfig:
    """How episodes are written."""

    # --- what is recorded
    task_id: str = ""  # task id (e.g. "wipe_whiteboard"), stored per episode
    instruction: str = ""  # language instruction; a source may override it per episode
    fps: int = C.FPS  # dataset rate [Hz]
    image_size: tuple[int, int] | None = None  # (H, W); None: taken from the first frame
    cameras: tuple[F.CameraInfo, ...] = ()  # intrinsics/extrinsics for meta/chip_vla.json
    robot_type: str = F.ROBOT_TYPE
    # --- which episodes are kept
    keep_failures: bool = True  # False: failed episodes are dropped and another attempt is made
    max_attempts: int | None = None  # attempts before giving up; None: 3 * n (only without keep_failures)
    seed: int = 0  # episode seed = seed + attempt
    max_episode_frames: int = int(C.EPISODE_TIME_LIMIT_S * C.FPS) + 1  # guard against a runaway source
    # --- video encoding (LeRobot's encoder)
    vcodec: str = "libsvtav1"  # LeRobot's default; "h264" decodes with more tools
    crf: int = 30
    gop: int = 2
    encoder_threads: int | None = None
    streaming_encoding: bool = True  # encode while frames arrive (no PNG round trip)

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) <= 0):
            raise ValueError(f"image_size must be (H, W) > 0, got {self.image_size}")
        if self.max_episode_frames <= 0:
            raise ValueError(f"max_episode_frames must be > 0, got {self.max_episode_frames}")
        if self.image_size is not None:
            check_encodable(*self.image_size, self.vcodec)


@dataclass(frozen=True)
class RecordSummary:
    """What :func:`record_episodes` did."""

    root: Path
    episodes: int  # episodes in the dataset now
    written: int  # episodes written by this call
    attempts: int  # attempts made by this call
    failures_dropped: int  # failed attempts not kept (keep_failures=False)
    frames_written: int
    elapsed_s: float
    repaired: tuple[str, ...] = ()  # files removed by the resume repair

    @property
    def record_fps(self) -> float:
        """Frames written per second of wall time (source + encoding + writing)."""
        return self.frames_written / self.elapsed_s if self.elapsed_s > 0 else 0.0


# ----------------------------------------------------------------------------- helpers
MIN_SVTAV1_SIZE = 32  # libsvtav1 kills the process with SIGFPE below this (measured: 16, 24 px crash)


def check_encodable(height: int, width: int, vcodec: str) -> None:
    """Refuse image sizes the video encoder cannot take (odd sizes with yuv420p, tiny AV1 frames)."""
    if height % 2 or width % 2:
        raise ValueError(f"image size {height}x{width} must be even (yuv420p video)")
    if vcodec == "libsvtav1" and min(height, width) < MIN_SVTAV1_SIZE:
        raise ValueError(f"image size {height}x{width} is below {MIN_SVTAV1_SIZE} px, which crashes libsvtav1; "
                         "use a larger image or RecorderConfig(vcodec='h264')")


# ----------------------------------------------------------------------------- recorder
class DatasetRecorder:
    """Writes episodes into ``root`` (a LeRobot v3.0 dataset), committing each one on its own.

    Use :meth:`begin_episode` / :meth:`add_frame` / :meth:`end_episode` (or
    :meth:`discard_episode`), or the one-call :meth:`record`. ``resume=True`` opens an existing
    recording (after :func:`repair`); otherwise ``root`` must not exist or be empty.
    """

    def __init__(self, root: Path | str, config: RecorderConfig | None = None, *, resume: bool = False) -> None:
        os.environ.setdefault("SVT_LOG", "1")  # libsvtav1 prints its banner per episode otherwise
        self.root = Path(root).absolute()
        self.config = config or RecorderConfig()
        self.repaired: list[str] = []
        self._ds: Any = None
        self._spec: EpisodeSpec | None = None
        self._n = 0
        self._assists_any = np.zeros(2, dtype=bool)
        self._files_before: set[str] = set()
        exists = self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir()))
        if exists:
            if not resume:
                raise OutputExistsError(self.root, "", "the output already exists",
                                        "a new folder, or resume=True (--resume) to continue its recording")
            self.repaired = repair(self.root)
            self.meta = load_chip_meta(self.root) or ChipMeta()  # repair() raised if it were missing
            self._image_size: tuple[int, int] | None = self._image_size_on_disk()
            fps = int(json.loads((self.root / "meta/info.json").read_text(encoding="utf-8"))["fps"])
            if fps != self.config.fps:
                raise ShapeError(self.root / "meta/info.json", "fps", f"is {fps} on disk but the config asks for "
                                 f"{self.config.fps}", "the same fps when resuming")
            if self.config.image_size is not None and tuple(self.config.image_size) != self._image_size:
                raise ShapeError(self.root / "meta/info.json", C.OBS_IMAGE_LEFT,
                                 f"images are {self._image_size} on disk but the config asks for "
                                 f"{tuple(self.config.image_size)}", "the same image size when resuming")
        else:
            self.meta = ChipMeta(fps=self.config.fps, cameras=list(self.config.cameras),
                                 assists=list(F.ASSIST_NAMES))
            self._image_size = tuple(self.config.image_size) if self.config.image_size else None
            if self._image_size is not None:
                self._create(*self._image_size)

    # ------------------------------------------------------------------ properties
    @property
    def num_episodes(self) -> int:
        return len(self.meta.episodes)

    @property
    def next_spec(self) -> EpisodeSpec:
        a = self.meta.next_attempt
        return EpisodeSpec(index=self.num_episodes, attempt=a, seed=self.config.seed + a)

    # ------------------------------------------------------------------ creation / sessions
    def _image_size_on_disk(self) -> tuple[int, int]:
        info = json.loads((self.root / "meta/info.json").read_text(encoding="utf-8"))
        shape = info["features"][C.OBS_IMAGE_LEFT]["shape"]
        return int(shape[0]), int(shape[1])

    def _create(self, height: int, width: int) -> None:
        """Create the empty dataset under a temp name, write the sidecar, rename into place."""
        from lerobot.datasets import LeRobotDataset

        check_encodable(height, width, self.config.vcodec)
        if self.root.exists():
            self.root.rmdir()  # empty (checked in __init__)
        tmp = self.root.with_name(f".{self.root.name}.creating-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            ds = LeRobotDataset.create(F.REPO_ID, self.config.fps, F.chip_features(height, width), root=tmp,
                                       robot_type=self.config.robot_type, use_videos=True)
            ds.finalize()
            self.meta.commit = {**metadata_snapshot(tmp), "episode_meta_files": []}
            save_chip_meta(tmp, self.meta)
            os.rename(tmp, self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._image_size = (height, width)

    def _open_session(self) -> Any:
        from lerobot.configs import RGBEncoderConfig
        from lerobot.datasets import LeRobotDataset

        enc = RGBEncoderConfig(vcodec=self.config.vcodec, crf=self.config.crf, g=self.config.gop)
        with scratch_datasets_cache(), quiet_datasets():
            return LeRobotDataset.resume(
                F.REPO_ID, root=self.root, video_backend="pyav", rgb_encoder=enc,
                encoder_threads=self.config.encoder_threads,
                streaming_encoding=self.config.streaming_encoding,
                # never drop a frame: the queue holds a whole episode if the encoder lags
                encoder_queue_maxsize=self.config.max_episode_frames + 1)

    # ------------------------------------------------------------------ episode API
    def begin_episode(self, spec: EpisodeSpec | None = None) -> EpisodeSpec:
        if self._spec is not None:
            raise RuntimeError("begin_episode() called twice; end or discard the current episode first")
        self._spec = spec or self.next_spec
        self._n = 0
        self._assists_any[:] = False
        if self._image_size is not None:
            self._start_session()
        return self._spec

    def _start_session(self) -> None:
        self._files_before = payload_files(self.root)
        self._ds = self._open_session()

    def _where(self) -> str:
        return f"{self.root} (episode {self._spec.index if self._spec else '?'}, frame {self._n})"

    def _check_frame(self, f: Frame) -> dict[str, np.ndarray]:
        where = self._where()
        out: dict[str, np.ndarray] = {}
        for key, img in ((C.OBS_IMAGE_LEFT, f.left), (C.OBS_IMAGE_RIGHT, f.right)):
            a = np.asarray(img)
            if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
                raise ShapeError(where, key, f"got shape {a.shape} dtype {a.dtype}", "a (H, W, 3) uint8 RGB image")
            if self._image_size is not None and a.shape[:2] != self._image_size:
                raise ShapeError(where, key, f"got {a.shape[:2]}", f"(H, W) = {self._image_size} like the dataset")
            out[key] = a
        vecs = ((C.OBS_STATE, f.state, layout.STATE_DIM, layout.STATE_NAMES),
                (C.ACTION, f.action, layout.ACTION_DIM, layout.ACTION_NAMES),
                (C.CONTACT_FORCE, f.contact_force, 2, F.CONTACT_FORCE_NAMES),
                (C.ASSISTS, f.assists, 2, F.ASSIST_NAMES))
        for key, v, dim, names in vecs:
            a = np.zeros(dim) if v is None else np.asarray(v, dtype=np.float64)
            if a.shape != (dim,):
                raise ShapeError(where, key, f"got shape {a.shape}", f"shape ({dim},) in the order {names[0]}, ...")
            check_finite(a[None], where, key, names)
            out[key] = a.astype(np.float32)
        check_action_ranges(out[C.ACTION][None].astype(np.float64), where)
        return out

    def add_frame(self, frame: Frame | Mapping[str, Any]) -> None:
        if self._spec is None:
            raise RuntimeError("add_frame() before begin_episode()")
        f = as_frame(frame)
        if self._n >= self.config.max_episode_frames:
            raise ShapeError(self._where(), "frames", "the source yielded too many frames",
                             f"at most max_episode_frames={self.config.max_episode_frames} per episode")
        if self._image_size is None:  # first frame of a new dataset fixes the image size
            h, w = np.asarray(f.left).shape[:2]
            self._create(int(h), int(w))
            self._start_session()
        vals = self._check_frame(f)
        self._assists_any |= vals[C.ASSISTS] > 0.5
        vals["task"] = self.config.instruction or "(unset)"  # replaced in end_episode
        vals[C.EPISODE_SUCCESS] = np.array([False])  # replaced in end_episode
        self._ds.add_frame(vals)
        self._n += 1

    def end_episode(self, result: EpisodeResult | bool) -> EpisodeRecord:
        """Save, finalize and commit the episode; returns its record."""
        if self._spec is None:
            raise RuntimeError("end_episode() before begin_episode()")
        res = result if isinstance(result, EpisodeResult) else EpisodeResult(success=bool(result))
        instruction = res.instruction or self.config.instruction
        if self._n == 0:
            self.discard_episode(count_attempt=True)
            raise EmptyEpisodeError(self._where(), "frames", "the source yielded no frame", "at least 1 frame")
        if not instruction:
            self.discard_episode(count_attempt=False)
            raise ValueError("no instruction: set RecorderConfig.instruction or return EpisodeResult(instruction=...)")
        spec, n = self._spec, self._n
        try:
            buf = self._ds.writer.episode_buffer
            if buf is None or len(buf.get("task", ())) != n or C.EPISODE_SUCCESS not in buf:
                raise RuntimeError("LeRobot's episode buffer layout changed; chip_vla.data.recorder needs updating")
            buf["task"] = [instruction] * n
            buf[C.EPISODE_SUCCESS] = [np.array([bool(res.success)])] * n
            with quiet_datasets():
                self._ds.save_episode()
                self._ds.finalize()
            self._verify_videos(n)
            meta_file, old_meta_files = consolidate_episode_meta(self.root)
            files = sorted(f for f in payload_files(self.root) - self._files_before if not f.startswith("meta/"))
            rec = EpisodeRecord(index=spec.index, length=n, success=bool(res.success), instruction=instruction,
                                task_id=self.config.task_id, seed=spec.seed, attempt=spec.attempt,
                                assists={a: bool(on) for a, on in zip(F.ASSIST_NAMES, self._assists_any, strict=True)},
                                info=dict(res.info), files=files)
            self.meta.episodes.append(rec)
            self.meta.next_attempt = max(self.meta.next_attempt, spec.attempt + 1)
            self.meta.commit = {**metadata_snapshot(self.root), "episode_meta_files": [meta_file]}
            save_chip_meta(self.root, self.meta)  # <- commit point
            for old in old_meta_files:
                old.unlink(missing_ok=True)
        except BaseException:
            self._ds = None
            self._spec = None
            if self.meta.episodes and self.meta.episodes[-1].index == spec.index:
                self.meta.episodes.pop()
            repair(self.root)
            raise
        remove_staging(self.root)
        self._ds = None
        self._spec = None
        return rec

    def _verify_videos(self, n: int) -> None:
        ep = self._ds.meta.latest_episode
        fps = self.config.fps
        for key in C.OBS_IMAGES:
            t0 = float(np.ravel(ep[f"videos/{key}/from_timestamp"])[0])
            t1 = float(np.ravel(ep[f"videos/{key}/to_timestamp"])[0])
            if abs((t1 - t0) * fps - n) > 0.5:
                raise VideoError(self.root, key, f"the encoded video holds {(t1 - t0) * fps:.1f} frames for an "
                                 f"episode of {n}", "one video frame per table row (a frame was dropped)")

    def discard_episode(self, *, count_attempt: bool = True) -> None:
        """Drop the episode in progress (nothing of it stays on disk)."""
        if self._ds is not None:
            with contextlib.suppress(Exception):
                self._ds.clear_episode_buffer()
            with contextlib.suppress(Exception):
                self._ds.finalize()
        spec = self._spec
        self._ds = None
        self._spec = None
        if self.root.exists() and load_chip_meta(self.root) is not None:
            repair(self.root)
            if count_attempt and spec is not None:
                self.meta.next_attempt = max(self.meta.next_attempt, spec.attempt + 1)
                self.meta.failures_dropped += 1
                save_chip_meta(self.root, self.meta)

    def record(self, frames: Iterator[Frame | Mapping[str, Any]], spec: EpisodeSpec | None = None,
               keep: Callable[[EpisodeResult], bool] | None = None) -> tuple[EpisodeRecord | None, EpisodeResult]:
        """Run one episode from a generator (its return value is the result); discard it if ``keep`` says no."""
        self.begin_episode(spec)
        try:
            while True:
                try:
                    frame = next(frames)
                except StopIteration as stop:
                    value = stop.value
                    break
                self.add_frame(frame)
        except BaseException:
            self.discard_episode(count_attempt=False)
            raise
        if value is None:
            self.discard_episode(count_attempt=False)
            raise TypeError("the episode source must return EpisodeResult(...) or a bool success at its end")
        res = value if isinstance(value, EpisodeResult) else EpisodeResult(success=bool(value))
        if keep is not None and not keep(res):
            self.discard_episode(count_attempt=True)
            return None, res
        return self.end_episode(res), res

    def close(self) -> None:
        """Discard an unfinished episode and write the normalisation stats (meta/chip_vla_stats.json)."""
        if self._spec is not None:
            self.discard_episode(count_attempt=False)
        if self.num_episodes:
            from chip_vla.data.stats import write_dataset_stats

            write_dataset_stats(self.root)

    def __enter__(self) -> DatasetRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
                    resume: bool = False, workers: int = 1,
                    on_episode: Callable[[EpisodeSpec, EpisodeResult, EpisodeRecord | None], None] | None = None,
                    ) -> RecordSummary:
    """Record until the dataset at ``out`` holds ``n`` episodes (counting those already there on resume).

    source: ``source(spec)`` -> generator of frames returning an EpisodeResult / bool (see module doc).
    workers: > 1 runs sources in that many processes (``source`` must be picklable: a module-level
        function or a dataclass instance); the main process encodes and writes. An interruption
        then loses the episodes in flight (at most ``workers``).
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
        if workers == 1:
            while not done():
                spec = rec.next_spec
                r, res = rec.record(source(spec), spec, keep)
                after(spec, r, res)
        else:
            _record_parallel(rec, source, workers, keep, done, after)
    finally:
        rec.close()
    if rec.num_episodes < n:
        log.warning("%s: only %d of %d episodes after %d attempts", out, rec.num_episodes, n, attempts)
    return RecordSummary(root=rec.root, episodes=rec.num_episodes, written=rec.num_episodes - start_eps,
                         attempts=attempts, failures_dropped=dropped, frames_written=frames,
                         elapsed_s=time.perf_counter() - t0, repaired=tuple(rec.repaired))


def _record_parallel(rec: DatasetRecorder, source: EpisodeSource, workers: int,
                     keep: Callable[[EpisodeResult], bool], done: Callable[[], bool],
                     after: Callable[[EpisodeSpec, EpisodeRecord | None, EpisodeResult], None]) -> None:
    import concurrent.futures as cf
    import multiprocessing as mp

    next_attempt = rec.meta.next_attempt
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending: set[cf.Future] = set()

        def submit() -> None:
            nonlocal next_attempt
            spec = EpisodeSpec(index=-1, attempt=next_attempt, seed=rec.config.seed + next_attempt)
            next_attempt += 1
            pending.add(pool.submit(_collect_episode, source, spec))

        for _ in range(workers):
            submit()
        try:
            while pending:
                finished, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in finished:
                    pending.discard(fut)
                    wspec, frames, value = fut.result()
                    if done():
                        continue
                    spec = EpisodeSpec(index=rec.num_episodes, attempt=wspec.attempt, seed=wspec.seed)
                    r, res = rec.record(_replay(frames, value), spec, keep)
                    after(spec, r, res)
                    if not done():
                        submit()
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


__all__ = [
    "DataError", "DatasetRecorder", "EpisodeResult", "EpisodeSource", "EpisodeSpec", "Frame",
    "RecordSummary", "RecorderConfig", "as_frame", "record_episodes", "repair",
]
