"""Ingest a dataset recorded elsewhere (LeRobot v3.0, or v2.1 + modality.json) as a chip_vla dataset.

The source is only read (LeRobot v3.0 through LeRobot's metadata class, v2.1 through
:mod:`chip_vla.data.lerobot_v21`). A mapping (:mod:`chip_vla.data.mapping`) turns its
features into CHIP's state and action; every episode is checked (shapes, finite values,
timestamps, compliance and closure ranges, one video frame per row) and written through the
recorder. The output appears only when every episode converted: it is built in a temporary
sibling folder and renamed (:func:`chip_vla.data.atomic.atomic_output_dir`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla.data.atomic import atomic_output_dir
from chip_vla.data.errors import EmptyEpisodeError, MappingError
from chip_vla.data.mapping import identity_mapping, load_mapping_file, resolve_mapping
from chip_vla.data.meta import load_chip_meta, save_chip_meta
from chip_vla.data.reader import DatasetReader, open_dataset
from chip_vla.data.recorder import DatasetRecorder, EpisodeResult, EpisodeSpec, Frame, RecorderConfig
from chip_vla.data.validate import check_action_ranges, check_finite

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestReport:
    out: Path
    source: Path
    source_format: str
    episodes: int
    frames: int
    filled: tuple[str, ...]  # CHIP fields filled with neutral values (fill_unmapped: neutral)
    elapsed_s: float


def _is_chip_layout(reader: DatasetReader) -> bool:
    try:
        reader.check_chip_schema()
    except Exception:  # noqa: BLE001 - any mismatch means "not CHIP layout"
        return False
    return True


def _instruction(reader: DatasetReader, ep: Any, cols: dict[str, Any]) -> str:
    if ep.tasks:
        return ep.tasks[0]
    if "task_index" in cols and len(cols["task_index"]):
        return reader.task_of(int(cols["task_index"].reshape(-1)[0]), ep.data_path)
    raise MappingError(ep.data_path, "task_index", "the episode has no task string",
                       "tasks in the episode metadata, a task_index column, or `instruction:` in the mapping")


def ingest(src: Path | str, out: Path | str, mapping: Path | str | dict[str, Any] | None = None, *,
           image_size: int | tuple[int, int] | None = None, task_id: str = "", overwrite: bool = False,
           vcodec: str = "libsvtav1") -> IngestReport:
    """Convert the dataset at ``src`` into a chip_vla dataset at ``out``.

    mapping: a YAML file, an already-parsed dict, or None for a source already in CHIP layout.
    image_size: output (H, W) or a square size; None keeps the source resolution.
    """
    t0 = time.perf_counter()
    src = Path(src)
    reader = open_dataset(src, use_lerobot=True)
    if mapping is None:
        if not _is_chip_layout(reader):
            raise MappingError("<no mapping>", "", f"{src} is not in CHIP layout and no mapping was given",
                               "--mapping map.yaml (docs/data.md)")
        raw, file = identity_mapping(reader), "<identity mapping>"
    elif isinstance(mapping, dict):
        raw, file = mapping, "<mapping dict>"
    else:
        raw, file = load_mapping_file(mapping), str(mapping)
    rm = resolve_mapping(raw, reader, file)
    if not reader.episodes:
        raise EmptyEpisodeError(reader.root / "meta", "episodes", "the dataset has no episodes", "at least one episode")
    if image_size is None:
        size = reader.image_size(rm.cameras["left"])
    else:
        size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    if reader.fps != C.FPS:
        log.warning("%s runs at %d fps; chip_vla policies run at %d Hz (no resampling is done)", src, reader.fps, C.FPS)
    cfg = RecorderConfig(task_id=task_id, instruction=rm.instruction or "", fps=reader.fps, image_size=size,
                         vcodec=vcodec)
    frames = 0
    with atomic_output_dir(out, overwrite=overwrite) as tmp:
        rec = DatasetRecorder(tmp, cfg)
        needed = list(dict.fromkeys([*rm.columns, *(["task_index"] if "task_index" in reader.features else [])]))
        for k, ep in enumerate(reader.episodes):
            cols = reader.read_columns(ep, needed)
            if "task_index" in cols:
                for t in np.unique(cols["task_index"]):
                    reader.task_of(int(t), ep.data_path)
            arrays = rm.apply(cols, ep.length, ep.data_path)
            for key in (C.OBS_STATE, C.ACTION, C.CONTACT_FORCE):
                check_finite(arrays[key], ep.data_path, f"{key} (after mapping {file})")
            check_action_ranges(arrays[C.ACTION], ep.data_path, field=f"{C.ACTION} (after mapping {file})")
            left = reader.read_frames(ep, rm.cameras["left"], size)
            right = reader.read_frames(ep, rm.cameras["right"], size)
            instruction = rm.instruction or _instruction(reader, ep, cols)
            rec.begin_episode(EpisodeSpec(index=k, attempt=k, seed=None))
            for t in range(ep.length):
                rec.add_frame(Frame(left[t], right[t], arrays[C.OBS_STATE][t], arrays[C.ACTION][t],
                                    arrays[C.CONTACT_FORCE][t], None))
            rec.end_episode(EpisodeResult(success=bool(arrays["success"]), instruction=instruction,
                                          info={"source_episode": ep.index}))
            frames += ep.length
        rec.close()
        meta = load_chip_meta(tmp)
        if meta is not None:
            meta.source = {"path": str(src.absolute()), "format": reader.format, "mapping": file, "raw_mapping": raw,
                           "filled": list(rm.filled)}
            save_chip_meta(tmp, meta)
    return IngestReport(Path(out).absolute(), src.absolute(), reader.format, len(reader.episodes), frames, rm.filled,
                        time.perf_counter() - t0)
