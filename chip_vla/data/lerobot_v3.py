"""LeRobot v3.0 datasets, read through LeRobot's own metadata (``LeRobotDatasetMetadata``).

LeRobot resolves the episode → (data file, video file, time range) mapping; the rows are then
read with pyarrow (one file may hold many episodes) and the frames decoded sequentially
(:mod:`chip_vla.data.video`), which is much faster than LeRobot's per-frame ``__getitem__``.

LeRobot falls back to downloading from the Hub when local metadata files are missing, so the
reader checks them first and never lets it go online.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla.data import features as F
from chip_vla.data.errors import FormatError, MissingFileError
from chip_vla.data.reader import DatasetReader, EpisodeMeta, VideoRef, check_episode_entry


@contextlib.contextmanager
def scratch_datasets_cache() -> Iterator[None]:
    """Point HF ``datasets``' cache at a throw-away folder while LeRobot loads ``meta/episodes``.

    Every load caches an Arrow copy of the episode table under ``$HF_HOME``; repeated loads
    (one per recorded episode) would leave O(n²) cache behind. The loaded tables stay valid
    after the folder is removed (they are memory-mapped; POSIX keeps unlinked files alive).
    """
    import datasets

    old = datasets.config.HF_DATASETS_CACHE
    tmp = tempfile.mkdtemp(prefix="chip_vla_hfds_")
    datasets.config.HF_DATASETS_CACHE = Path(tmp)
    try:
        yield
    finally:
        datasets.config.HF_DATASETS_CACHE = old
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def quiet_datasets() -> Iterator[None]:
    """Silence HF ``datasets``' per-call progress bars (LeRobot's save_episode prints one per episode)."""
    from datasets.utils import logging as dlog

    was = dlog.is_progress_bar_enabled()
    dlog.disable_progress_bar()
    try:
        yield
    finally:
        if was:
            dlog.enable_progress_bar()


class V3Reader(DatasetReader):
    """A LeRobot v3.0 dataset folder.

    use_lerobot: resolve the episode table through LeRobot's ``LeRobotDatasetMetadata`` (what
        ingest does: the source is read the way LeRobot reads it). Otherwise the same
        ``meta/episodes`` and ``meta/tasks.parquet`` files are read with pyarrow, which avoids
        importing LeRobot (~10 s on 2 cores) for inspection and training.
    """

    format = "lerobot_v3.0"

    def __init__(self, root: Path | str, use_lerobot: bool = False) -> None:
        super().__init__(root)
        total = int(self.info.get("total_episodes", 0))
        ep_files = sorted((self.root / "meta/episodes").glob("*/*.parquet"))
        if total > 0 and not ep_files:
            raise MissingFileError(self.root / "meta/episodes", "", "no episode metadata files",
                                   f"meta/episodes/chunk-*/file-*.parquet for {total} episodes")
        tasks_path = self.root / "meta/tasks.parquet"
        if total > 0 and not tasks_path.is_file():
            raise MissingFileError(tasks_path, "", "not found", "LeRobot v3.0's task table")
        for key in ("data_path", *(("video_path",) if self.video_keys else ())):
            if not self.info.get(key):
                raise FormatError(self.info_path, key, "missing", "LeRobot v3.0's file path template")
        if total == 0:
            rows: list[dict[str, Any]] = []
        elif use_lerobot:
            rows = self._rows_via_lerobot()
        else:
            rows = self._rows_via_pyarrow(ep_files, tasks_path)
        seen: set[int] = set()
        ep_path = self.root / "meta/episodes"
        for r in rows:
            try:
                idx = int(r["episode_index"])
                length = int(r["length"])
                data_path = self.root / self.info["data_path"].format(
                    chunk_index=int(r["data/chunk_index"]), file_index=int(r["data/file_index"]))
                videos = {}
                for key in self.video_keys:
                    vpath = self.root / self.info["video_path"].format(
                        video_key=key, chunk_index=int(r[f"videos/{key}/chunk_index"]),
                        file_index=int(r[f"videos/{key}/file_index"]))
                    videos[key] = VideoRef(vpath, float(r[f"videos/{key}/from_timestamp"]))
            except KeyError as e:
                raise FormatError(ep_path, str(e.args[0]), "column missing in the episode metadata",
                                  "LeRobot v3.0's episode columns") from None
            check_episode_entry(seen, idx, length, ep_path)
            self.episodes.append(EpisodeMeta(idx, length, tuple(str(t) for t in r["tasks"]), data_path, videos))

    def _rows_via_pyarrow(self, ep_files: list[Path], tasks_path: Path) -> list[dict[str, Any]]:
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = []
        for f in ep_files:
            try:
                schema = pq.read_schema(f)
                cols = [c for c in schema.names if not c.startswith("stats/")]
                rows += pq.read_table(f, columns=cols).to_pylist()
            except Exception as e:  # noqa: BLE001 - pyarrow raises ArrowInvalid / OSError on corrupt files
                raise FormatError(f, "", f"cannot read parquet ({e})", "a complete parquet file") from None
        try:
            tasks = pq.read_table(tasks_path).to_pylist()
        except Exception as e:  # noqa: BLE001
            raise FormatError(tasks_path, "", f"cannot read parquet ({e})", "a complete parquet file") from None
        try:
            self.tasks = [str(t["task"]) for t in sorted(tasks, key=lambda t: int(t["task_index"]))]
        except KeyError as e:
            raise FormatError(tasks_path, str(e.args[0]), "column missing", "columns task, task_index") from None
        return rows

    def _rows_via_lerobot(self) -> list[dict[str, Any]]:
        from lerobot.datasets import LeRobotDatasetMetadata

        try:
            with scratch_datasets_cache(), quiet_datasets():
                self.lerobot_meta = LeRobotDatasetMetadata(F.REPO_ID, root=self.root)
                rows = [dict(r) for r in self.lerobot_meta.episodes]
        except (FileNotFoundError, NotADirectoryError) as e:
            raise MissingFileError(self.root, "", f"LeRobot cannot load the metadata ({e})",
                                   "a complete LeRobot v3.0 meta/ folder") from None
        except Exception as e:  # noqa: BLE001 - pyarrow/datasets raise many types on corrupt files
            raise FormatError(self.root / "meta", "", f"LeRobot cannot load the metadata ({type(e).__name__}: {e})",
                              "valid LeRobot v3.0 metadata") from None
        tasks = self.lerobot_meta.tasks
        if tasks is not None:
            self.tasks = [str(t) for t in tasks.sort_values("task_index").index]
        return rows

    def _episode_table(self, ep: EpisodeMeta) -> Any:
        import pyarrow.compute as pc

        table = self._read_parquet(ep.data_path)
        if "episode_index" not in table.column_names:
            raise FormatError(ep.data_path, "episode_index", "column missing", "LeRobot's episode_index column")
        col = table.column("episode_index")
        mask = pc.equal(col, ep.index)
        sub = table.filter(mask)
        if sub.num_rows and "frame_index" in sub.column_names:
            fi = np.asarray(sub.column("frame_index").to_numpy())
            if np.any(np.diff(fi) <= 0):
                sub = sub.sort_by("frame_index")
        return sub
