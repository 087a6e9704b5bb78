"""The episode-at-a-time writer behind :func:`chip_vla.data.recorder.record_episodes` (see that module's doc).

:class:`DatasetRecorder` runs one LeRobot write session per episode (``resume()`` -> frames ->
``save_episode()`` -> ``finalize()``) and commits the episode by atomically replacing
``meta/chip_vla.json``; ``resume=True`` repairs whatever an interrupted session left.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Callable, Iterator, Mapping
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
from chip_vla.data.errors import EmptyEpisodeError, OutputExistsError, ShapeError, VideoError
from chip_vla.data.lerobot_v3 import quiet_datasets, scratch_datasets_cache
from chip_vla.data.meta import ChipMeta, EpisodeRecord, load_chip_meta, save_chip_meta
from chip_vla.data.recorder_config import RecorderConfig, check_encodable
from chip_vla.data.source import EpisodeResult, EpisodeSpec, Frame, as_frame
from chip_vla.data.validate import check_action_ranges, check_finite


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

        check_encodable(height, width, self.config.vcodec, self.config.pix_fmt)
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
        from lerobot.datasets import LeRobotDataset

        enc = self.config.encoder()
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


__all__ = ["DatasetRecorder"]
