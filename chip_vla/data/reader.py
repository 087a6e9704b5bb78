"""Read-only access to LeRobot datasets (v3.0 and v2.1), the one interface ingest, export,
inspection and the training view share.

:func:`open_dataset` looks at ``meta/info.json``'s ``codebase_version`` and returns a
:class:`~chip_vla.data.lerobot_v3.V3Reader` or :class:`~chip_vla.data.lerobot_v21.V21Reader`.
Readers never write into the dataset folder.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.errors import (
    DuplicateEpisodeError,
    EmptyEpisodeError,
    FormatError,
    MissingFeatureError,
    MissingFileError,
    ShapeError,
)
from chip_vla.data.validate import check_finite, check_timestamps
from chip_vla.data.video import decode_episode_frames

INFO_PATH = "meta/info.json"


@dataclass(frozen=True)
class VideoRef:
    """Where one episode's frames of one camera are: file and time range [s] inside it."""

    path: Path
    from_ts: float


@dataclass(frozen=True)
class EpisodeMeta:
    """One episode as the dataset's metadata describes it."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_path: Path
    videos: dict[str, VideoRef] = field(default_factory=dict)


def load_info(root: Path) -> dict[str, Any]:
    path = Path(root) / INFO_PATH
    if not path.is_file():
        raise MissingFileError(path, "", "not found", "a LeRobot dataset folder with meta/info.json")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(path, "", f"cannot parse JSON ({e})", "LeRobot's info.json") from None
    for key in ("codebase_version", "fps", "features"):
        if key not in info:
            raise FormatError(path, key, "missing", "LeRobot's info.json with codebase_version, fps, features")
    return info


def check_episode_entry(seen: set[int], idx: int, length: int, file: Path, where: str = "") -> None:
    """An episode index must be new and its length positive; adds ``idx`` to ``seen``."""
    if idx in seen:
        raise DuplicateEpisodeError(file, "episode_index", f"episode {idx} appears twice{where}", "unique episode indices")
    seen.add(idx)
    if length <= 0:
        raise EmptyEpisodeError(file, f"episode {idx}", f"has length {length}", "at least 1 frame per episode")


def column_to_numpy(col: Any, file: Path, field: str) -> np.ndarray:
    """A pyarrow column (scalars, fixed/variable lists) -> numpy (T,) or (T, D)."""
    import pyarrow as pa

    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    t = arr.type
    if pa.types.is_fixed_size_list(t):
        return np.asarray(arr.flatten().to_numpy(zero_copy_only=False)).reshape(len(arr), t.list_size)
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        rows = arr.to_pylist()
        widths = {len(r) if r is not None else -1 for r in rows}
        if len(widths) != 1 or -1 in widths:
            raise ShapeError(file, field, f"rows have varying lengths {sorted(widths)[:5]}", "one fixed width per row")
        return np.asarray(rows)
    return np.asarray(arr.to_numpy(zero_copy_only=False))


class DatasetReader:
    """Common part of the readers. Subclasses fill ``episodes`` and ``tasks``."""

    format: str = "?"

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).absolute()
        if not self.root.is_dir():
            raise MissingFileError(self.root, "", "not a folder", "a LeRobot dataset folder")
        self.info = load_info(self.root)
        self.fps: int = int(self.info["fps"])
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.episodes: list[EpisodeMeta] = []
        self.tasks: list[str] = []
        self.modality: dict[str, Any] | None = None
        self._table_cache: tuple[Path, Any] | None = None

    # ------------------------------------------------------------------ schema
    @property
    def info_path(self) -> Path:
        return self.root / INFO_PATH

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    def feature_width(self, key: str) -> int:
        shape = self.features[key].get("shape", [1])
        return int(np.prod(shape))

    def require_features(self, keys: Sequence[str], why: str) -> None:
        for key in keys:
            if key not in self.features:
                have = ", ".join(sorted(self.features))
                raise MissingFeatureError(self.info_path, key, f"not among the features ({have})", why)

    def check_chip_schema(self) -> None:
        """Raise unless this is a chip_vla dataset (state 58, action 35, left/right video)."""
        why = "a chip_vla dataset (chip_vla.data.features)"
        self.require_features([C.OBS_STATE, C.ACTION, *C.OBS_IMAGES], why)
        for key, dim in ((C.OBS_STATE, layout.STATE_DIM), (C.ACTION, layout.ACTION_DIM)):
            shape = tuple(self.features[key].get("shape", ()))
            if shape != (dim,):
                raise ShapeError(self.info_path, key, f"declares shape {shape}", f"shape ({dim},) (chip_vla.layout)")
        for key in C.OBS_IMAGES:
            if self.features[key].get("dtype") != "video":
                raise ShapeError(self.info_path, key, f"has dtype {self.features[key].get('dtype')}", "a video feature")

    def image_size(self, key: str = C.OBS_IMAGE_LEFT) -> tuple[int, int]:
        f = self.features[key]
        names = list(f.get("names") or ["height", "width", "channels"])
        shape = list(f["shape"])
        try:
            return int(shape[names.index("height")]), int(shape[names.index("width")])
        except ValueError:
            return int(shape[0]), int(shape[1])

    # ------------------------------------------------------------------ data
    def _episode_table(self, ep: EpisodeMeta) -> Any:
        """The episode's rows as a pyarrow table (subclasses may slice a shared file)."""
        raise NotImplementedError

    def _read_parquet(self, path: Path) -> Any:
        import pyarrow.parquet as pq

        if self._table_cache is not None and self._table_cache[0] == path:
            return self._table_cache[1]
        if not path.is_file():
            raise MissingFileError(path, "", "data file not found", "the parquet file named by the metadata")
        try:
            table = pq.read_table(path)
        except Exception as e:  # pyarrow raises ArrowInvalid / OSError for truncated files
            raise FormatError(path, "", f"cannot read parquet ({e})", "a complete parquet file") from None
        self._table_cache = (path, table)
        return table

    def read_columns(self, ep: EpisodeMeta, keys: Sequence[str], validate: bool = True) -> dict[str, np.ndarray]:
        """Columns of one episode; numeric vectors as (T, D) float64, checked for shape/finiteness.

        Also checks the row count against the metadata and the timestamps against fps.
        """
        table = self._episode_table(ep)
        out: dict[str, np.ndarray] = {}
        for key in keys:
            if key not in table.column_names:
                raise MissingFeatureError(ep.data_path, key, f"column missing (columns: {', '.join(table.column_names)})",
                                          f"the column {key!r} declared in meta/info.json")
            a = column_to_numpy(table.column(key), ep.data_path, key)
            if validate and key in self.features and self.features[key].get("dtype") not in ("string", "bool"):
                width = self.feature_width(key)
                if a.ndim == 1 and width == 1:
                    pass
                elif a.ndim != 2 or a.shape[1] != width:
                    raise ShapeError(ep.data_path, key, f"has rows of shape {a.shape[1:]}",
                                     f"shape {tuple(self.features[key]['shape'])} as declared in meta/info.json")
                if np.issubdtype(a.dtype, np.floating):
                    names = self.features[key].get("names")
                    check_finite(a.reshape(len(a), -1), ep.data_path, key, names if isinstance(names, list) else None,
                                 episode=ep.index)
            out[key] = a
        if validate:
            n = table.num_rows
            if n != ep.length:
                raise ShapeError(ep.data_path, "episode_index", f"episode {ep.index} has {n} rows",
                                 f"{ep.length} rows as the episode metadata says")
            if "timestamp" in table.column_names:
                check_timestamps(column_to_numpy(table.column("timestamp"), ep.data_path, "timestamp"),
                                 self.fps, ep.data_path, tol_s=max(1e-3, 0.1 / self.fps), episode=ep.index)
        return out

    def read_frames(self, ep: EpisodeMeta, key: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """(T, H, W, 3) uint8 frames of camera ``key`` for the episode (``size`` = (H, W) to resize)."""
        if key not in ep.videos:
            raise MissingFeatureError(self.info_path, key, "no such video feature",
                                      f"one of {', '.join(self.video_keys) or '(none)'}")
        ref = ep.videos[key]
        return decode_episode_frames(ref.path, ref.from_ts, ep.length, self.fps, size, field=key)

    def task_of(self, task_index: int, file: Path) -> str:
        if not 0 <= task_index < len(self.tasks):
            raise FormatError(file, "task_index", f"is {task_index}",
                              f"an index into the {len(self.tasks)} tasks of the dataset")
        return self.tasks[task_index]


def open_dataset(root: Path | str, use_lerobot: bool = False) -> DatasetReader:
    """A reader for the LeRobot dataset at ``root`` (v3.0 or v2.x, chosen by meta/info.json).

    use_lerobot: for v3.0, resolve episodes through LeRobot's own metadata class (ingest does).
    """
    root = Path(root)
    info = load_info(root)
    version = str(info["codebase_version"])
    if version.startswith("v3"):
        from chip_vla.data.lerobot_v3 import V3Reader

        return V3Reader(root, use_lerobot=use_lerobot)
    if version.startswith("v2"):
        from chip_vla.data.lerobot_v21 import V21Reader

        return V21Reader(root)
    raise FormatError(root / INFO_PATH, "codebase_version", f"is {version!r}", "'v3.0' or 'v2.1' (LeRobot)")
