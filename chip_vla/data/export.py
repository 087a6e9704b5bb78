"""Export a chip_vla dataset as LeRobot v2.1 + ``meta/modality.json``, the layout Isaac-GR00T fine-tunes on.

Output (Isaac-GR00T ``getting_started/LeRobot_compatible_data_schema.md``)::

    meta/info.json            codebase_version v2.1, data_path / video_path templates, features
    meta/episodes.jsonl       {"episode_index", "tasks", "length"} per line
    meta/tasks.jsonl          {"task_index", "task"} per line
    meta/episodes_stats.jsonl per-episode min/max/mean/std/count (LeRobot v2.1)
    meta/stats.json           mean/std/min/max/q01/q99 per numeric column (GR00T normalises with it)
    meta/modality.json        one entry per CHIP field; rot6d entries rotation_type "rotation_6d"
    meta/chip_vla.json        cameras, per-episode success (copied)
    data/chunk-000/episode_000000.parquet
    videos/chunk-000/observation.images.left/episode_000000.mp4

rot6d values are copied unchanged: chip_vla's rot6d is already the first two rows of R, which
is what GR00T's pytorch3d ``matrix_to_rotation_6d`` produces. Videos are re-encoded as H.264
(``video_codec="h264"``, readable by decord/torchcodec/PyAV) or copied (``"copy"``, AV1,
only when each episode has its own video file). Each episode's frames are decoded and checked
either way. The output is written in a temporary folder and renamed when complete.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla.data.atomic import atomic_output_dir, write_json_atomic
from chip_vla.data.errors import FormatError
from chip_vla.data.meta import STATS_PATH, load_chip_meta, save_chip_meta
from chip_vla.data.modality import TASK_ANNOTATION, chip_modality
from chip_vla.data.reader import open_dataset
from chip_vla.data.validate import check_action_ranges
from chip_vla.data.video import encode_mp4

DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
CHUNKS_SIZE = 1000
ANNOTATION_COLUMN = f"annotation.{TASK_ANNOTATION}"
VIDEO_CODECS = ("h264", "copy")


@dataclass(frozen=True)
class ExportReport:
    out: Path
    episodes: int
    frames: int
    video_codec: str
    elapsed_s: float


def _stats(x: np.ndarray, quantiles: bool) -> dict[str, Any]:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    d = {"mean": x.mean(0), "std": x.std(0), "min": x.min(0), "max": x.max(0)}
    if quantiles:
        d["q01"], d["q99"] = np.quantile(x, [0.01, 0.99], axis=0)
    out: dict[str, Any] = {k: v.tolist() for k, v in d.items()}
    out["count"] = [len(x)]
    return out


def _image_stats(frames: np.ndarray) -> dict[str, Any]:
    """LeRobot v2.1 image stats: per channel in [0, 1], shape (3, 1, 1)."""
    x = frames.reshape(-1, 3).astype(np.float64) / 255.0
    return {k: [[[float(v)]] for v in f(x, axis=0)] for k, f in
            (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))} | {"count": [len(frames)]}


def _fsl(a: np.ndarray) -> Any:
    import pyarrow as pa

    a = np.ascontiguousarray(a, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])


def export_v21(src: Path | str, out: Path | str, *, video_codec: str = "h264", crf: int = 18,
               overwrite: bool = False) -> ExportReport:
    """Write the chip_vla dataset at ``src`` as LeRobot v2.1 + modality.json at ``out``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if video_codec not in VIDEO_CODECS:
        raise ValueError(f"video_codec must be one of {VIDEO_CODECS}, got {video_codec!r}")
    t0 = time.perf_counter()
    reader = open_dataset(src)
    reader.check_chip_schema()
    extra = [k for k in (C.CONTACT_FORCE, C.ASSISTS) if k in reader.features]
    has_success = C.EPISODE_SUCCESS in reader.features
    numeric = [C.OBS_STATE, C.ACTION, *extra]
    all_cols: dict[str, list[np.ndarray]] = {k: [] for k in numeric}
    episodes_rows, ep_stats_rows = [], []
    tasks: list[str] = []
    index = 0
    with atomic_output_dir(out, overwrite=overwrite, kind="export") as tmp:
        for new_idx, ep in enumerate(reader.episodes):
            cols = reader.read_columns(ep, [*numeric, "task_index", *([C.EPISODE_SUCCESS] if has_success else [])])
            check_action_ranges(cols[C.ACTION], ep.data_path)
            n = ep.length
            ep_tasks = [reader.task_of(int(t), ep.data_path) for t in cols["task_index"].reshape(-1)]
            for t in dict.fromkeys(ep_tasks):
                if t not in tasks:
                    tasks.append(t)
            task_idx = np.array([tasks.index(t) for t in ep_tasks], dtype=np.int64)
            chunk = new_idx // CHUNKS_SIZE
            table = {
                **{k: _fsl(cols[k]) for k in numeric},
                "timestamp": pa.array((np.arange(n) / reader.fps).astype(np.float32)),
                "frame_index": pa.array(np.arange(n, dtype=np.int64)),
                "episode_index": pa.array(np.full(n, new_idx, dtype=np.int64)),
                "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
                "task_index": pa.array(task_idx),
                ANNOTATION_COLUMN: pa.array(task_idx),
                "next.done": pa.array(np.arange(n) == n - 1),
            }
            if has_success:
                table[C.EPISODE_SUCCESS] = pa.array(cols[C.EPISODE_SUCCESS].reshape(-1).astype(bool))
            path = tmp / DATA_PATH.format(episode_chunk=chunk, episode_index=new_idx)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.table(table), path)
            stats_row: dict[str, Any] = {k: _stats(cols[k], quantiles=False) for k in numeric}
            for key in C.OBS_IMAGES:
                vpath = tmp / VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=new_idx)
                frames = reader.read_frames(ep, key)  # decodes and checks one frame per row either way
                if video_codec == "copy":
                    ref = ep.videos[key]
                    if ref.from_ts != 0.0 or sum(e.videos[key].path == ref.path for e in reader.episodes) != 1:
                        raise FormatError(ref.path, key, "holds more than this episode",
                                          "one video file per episode for video_codec='copy' (use 'h264')")
                    vpath.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(ref.path, vpath)
                else:
                    encode_mp4(frames, vpath, reader.fps, codec="libx264", crf=crf)
                stats_row[key] = _image_stats(frames)
            for k in numeric:
                all_cols[k].append(cols[k])
            episodes_rows.append({"episode_index": new_idx, "tasks": list(dict.fromkeys(ep_tasks)), "length": n})
            ep_stats_rows.append({"episode_index": new_idx, "stats": stats_row})
            index += n
        _write_meta(tmp, reader, numeric, all_cols, episodes_rows, ep_stats_rows, tasks, index, video_codec, has_success)
        meta = load_chip_meta(reader.root)
        if meta is not None:
            meta.commit = None
            for rec in meta.episodes:
                rec.files = []
            meta.source = {"exported_from": str(reader.root), "format": reader.format}
            save_chip_meta(tmp, meta)
        if (reader.root / STATS_PATH).exists():
            shutil.copyfile(reader.root / STATS_PATH, tmp / STATS_PATH)
    return ExportReport(Path(out).absolute(), len(episodes_rows), index, video_codec, time.perf_counter() - t0)


def _write_meta(tmp: Path, reader: Any, numeric: list[str], all_cols: dict[str, list[np.ndarray]],
                episodes_rows: list[dict[str, Any]], ep_stats_rows: list[dict[str, Any]], tasks: list[str],
                total_frames: int, video_codec: str, has_success: bool) -> None:
    h, w = reader.image_size()
    codec = "h264" if video_codec == "h264" else reader.features[C.OBS_IMAGE_LEFT].get("info", {}).get("video.codec")
    video_ft = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                "info": {"video.fps": reader.fps, "video.height": h, "video.width": w, "video.channels": 3,
                         "video.codec": codec, "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                         "has_audio": False}}
    scalar = {"shape": [1], "names": None}
    features: dict[str, Any] = {key: dict(video_ft) for key in C.OBS_IMAGES}
    for k in numeric:
        f = reader.features[k]
        features[k] = {"dtype": "float32", "shape": list(f["shape"]), "names": f.get("names")}
    features |= {"timestamp": {"dtype": "float32", **scalar}, "frame_index": {"dtype": "int64", **scalar},
                 "episode_index": {"dtype": "int64", **scalar}, "index": {"dtype": "int64", **scalar},
                 "task_index": {"dtype": "int64", **scalar}, ANNOTATION_COLUMN: {"dtype": "int64", **scalar},
                 "next.done": {"dtype": "bool", **scalar}}
    if has_success:
        features[C.EPISODE_SUCCESS] = {"dtype": "bool", **scalar}
    n_eps = len(episodes_rows)
    info = {"codebase_version": "v2.1", "robot_type": reader.info.get("robot_type"), "total_episodes": n_eps,
            "total_frames": total_frames, "total_tasks": len(tasks), "total_videos": n_eps * len(C.OBS_IMAGES),
            "total_chunks": max(1, -(-n_eps // CHUNKS_SIZE)), "chunks_size": CHUNKS_SIZE, "fps": reader.fps,
            "splits": {"train": f"0:{n_eps}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features}
    write_json_atomic(tmp / "meta/info.json", info, indent=4)
    write_json_atomic(tmp / "meta/modality.json", chip_modality(), indent=4)
    stats = {k: _stats(np.concatenate(all_cols[k]), quantiles=True) for k in numeric}
    write_json_atomic(tmp / "meta/stats.json", stats, indent=4)
    for name, rows in (("episodes.jsonl", episodes_rows), ("episodes_stats.jsonl", ep_stats_rows),
                       ("tasks.jsonl", [{"task_index": i, "task": t} for i, t in enumerate(tasks)])):
        (tmp / "meta" / name).write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
