"""Ingest a dataset recorded elsewhere (LeRobot v3.0, or v2.1 + modality.json) as a chip_vla dataset.

Order of work, so that bad input fails fast and writes nothing:

1. the mapping (:mod:`chip_vla.data.mapping`) is checked against the source's
   ``meta/info.json`` (:mod:`chip_vla.data.schema`) *before* the source is loaded;
2. the frame rate is decided (:func:`output_fps`): a source at chip_vla's 20 Hz is copied; one
   at a higher rate is resampled to 20 Hz (:mod:`chip_vla.data.resample`); ``keep_fps=True``
   keeps the source rate exactly; anything else is refused with one line naming ``fps``;
3. the output folder is checked (``overwrite`` replaces only a folder chip_vla wrote,
   :mod:`chip_vla.data.atomic`);
4. the source is opened (LeRobot v3.0 through LeRobot's metadata class, v2.1 through
   :mod:`chip_vla.data.lerobot_v21`) and never written to; every episode is mapped, checked
   (shapes, finite values, timestamps, compliance/closure ranges, one video frame per row;
   errors name the episode index and frame) and written through the recorder into a
   temporary sibling folder renamed into place only when every episode converted.

Episodes of any length >= 1 are ingested; a 1-frame episode yields one training sample whose
action chunk is padded (``action_is_pad``), and the report lists such short episodes.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla.data.atomic import atomic_output_dir, check_output_free
from chip_vla.data.errors import EmptyEpisodeError, FpsMismatchError, MappingError
from chip_vla.data.mapping import ResolvedMapping, identity_mapping, load_mapping_file, resolve_mapping
from chip_vla.data.meta import load_chip_meta, save_chip_meta
from chip_vla.data.reader import DatasetReader, EpisodeMeta, open_dataset
from chip_vla.data.recorder import DatasetRecorder, EpisodeResult, EpisodeSpec, Frame, RecorderConfig
from chip_vla.data.resample import plan_resample, resample_episode
from chip_vla.data.schema import read_schema
from chip_vla.data.validate import check_action_ranges, check_finite
from chip_vla.provenance import dataset_fingerprint

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestReport:
    out: Path
    source: Path
    source_format: str
    episodes: int
    frames: int  # frames written (after resampling)
    filled: tuple[str, ...]  # CHIP fields filled with neutral values (fill_unmapped: neutral)
    elapsed_s: float
    source_fps: int = C.FPS  # the source's rate [Hz]
    fps: int = C.FPS  # the output's rate [Hz] (differs from C.FPS only with keep_fps)
    short_episodes: tuple[int, ...] = ()  # source episode indices with 1 frame (ingested; one padded sample)

    @property
    def resampled(self) -> bool:
        return self.fps != self.source_fps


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
    raise MappingError(ep.data_path, "task_index", f"episode {ep.index} has no task string",
                       "tasks in the episode metadata, a task_index column, or `instruction:` in the mapping")


def output_fps(source_fps: int, info_path: Path, *, keep_fps: bool = False) -> int:
    """The rate the ingested dataset is written at, or :class:`FpsMismatchError` (one line, names ``fps``)."""
    if source_fps == C.FPS or keep_fps:
        return source_fps
    if source_fps > C.FPS:
        return C.FPS
    raise FpsMismatchError(info_path, "fps", f"is {source_fps} but chip_vla datasets are {C.FPS} fps, and "
                           f"resampling up from {source_fps} fps would invent frames",
                           f"a source at >= {C.FPS} fps, or --keep-fps (keep_fps=True) to ingest it at "
                           f"{source_fps} fps exactly")


def resolve_source_mapping(schema: DatasetReader, mapping: Path | str | dict[str, Any] | None
                           ) -> tuple[ResolvedMapping, dict[str, Any], str]:
    """(resolved mapping, raw mapping, its name), checked against a source's schema (no episode read)."""
    if mapping is None:
        if not _is_chip_layout(schema):
            raise MappingError("<no mapping>", "", f"{schema.root} is not in CHIP layout and no mapping was given",
                               "--mapping map.yaml (docs/data.md)")
        raw, file = identity_mapping(schema), "<identity mapping>"
    elif isinstance(mapping, dict):
        raw, file = mapping, "<mapping dict>"
    else:
        raw, file = load_mapping_file(mapping), str(mapping)
    return resolve_mapping(raw, schema, file), raw, file


def _episode_arrays(reader: DatasetReader, rm: ResolvedMapping, ep: EpisodeMeta, needed: list[str],
                    file: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(mapped + checked CHIP arrays, raw columns) of one source episode."""
    cols = reader.read_columns(ep, needed)
    if "task_index" in cols:
        for t in np.unique(cols["task_index"]):
            reader.task_of(int(t), ep.data_path)
    arrays = rm.apply(cols, ep.length, ep.data_path, episode=ep.index)
    for key in (C.OBS_STATE, C.ACTION, C.CONTACT_FORCE):
        check_finite(arrays[key], ep.data_path, f"{key} (after mapping {file})", episode=ep.index)
    check_action_ranges(arrays[C.ACTION], ep.data_path, field=f"{C.ACTION} (after mapping {file})",
                        episode=ep.index)
    return arrays, cols


def ingest(src: Path | str, out: Path | str, mapping: Path | str | dict[str, Any] | None = None, *,
           image_size: int | tuple[int, int] | None = None, task_id: str = "", overwrite: bool = False,
           vcodec: str | None = None, keep_fps: bool = False) -> IngestReport:
    """Convert the dataset at ``src`` into a chip_vla dataset at ``out``.

    mapping: a YAML file, an already-parsed dict, or None for a source already in CHIP layout.
    image_size: output (H, W) or a square size; None keeps the source resolution.
    overwrite: replace ``out`` if it is a folder chip_vla wrote (anything else is refused untouched).
    vcodec: LeRobot video codec of the output; None: the recorder's default (lossless).
    keep_fps: write at the source's rate instead of resampling to 20 Hz (the training view then
        refuses the dataset unless the policy runs at that rate).
    """
    t0 = time.perf_counter()
    src = Path(src)
    schema = read_schema(src)
    rm, raw, file = resolve_source_mapping(schema, mapping)
    fps = output_fps(schema.fps, schema.info_path, keep_fps=keep_fps)
    check_output_free(Path(out).absolute(), overwrite)
    reader = open_dataset(src, use_lerobot=True)
    if not reader.episodes:
        raise EmptyEpisodeError(reader.root / "meta", "episodes", "the dataset has no episodes", "at least one episode")
    if image_size is None:
        size = reader.image_size(rm.cameras["left"])
    else:
        size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    if fps != C.FPS:
        log.warning("%s: kept at %d fps (keep_fps); chip_vla policies run at %d Hz", src, fps, C.FPS)
    codec = {} if vcodec is None else {"vcodec": vcodec}
    cfg = RecorderConfig(task_id=task_id, instruction=rm.instruction or "", fps=fps, image_size=size, **codec)
    frames, short = 0, []
    needed = list(dict.fromkeys([*rm.columns, *(["task_index"] if "task_index" in reader.features else [])]))
    with atomic_output_dir(out, overwrite=overwrite) as tmp:
        rec = DatasetRecorder(tmp, cfg)
        for k, ep in enumerate(reader.episodes):
            arrays, cols = _episode_arrays(reader, rm, ep, needed, file)
            left = reader.read_frames(ep, rm.cameras["left"], size)
            right = reader.read_frames(ep, rm.cameras["right"], size)
            if fps != reader.fps:
                plan = plan_resample(ep.length, reader.fps, fps)
                arrays = resample_episode(arrays, plan)
                left, right = left[plan.nearest], right[plan.nearest]
            n = len(arrays[C.ACTION])
            if ep.length == 1:
                short.append(ep.index)
            instruction = rm.instruction or _instruction(reader, ep, cols)
            rec.begin_episode(EpisodeSpec(index=k, attempt=k, seed=None))
            for t in range(n):
                rec.add_frame(Frame(left[t], right[t], arrays[C.OBS_STATE][t], arrays[C.ACTION][t],
                                    arrays[C.CONTACT_FORCE][t], None))
            rec.end_episode(EpisodeResult(success=bool(arrays["success"]), instruction=instruction,
                                          info={"source_episode": ep.index, "source_frames": ep.length}))
            frames += n
        rec.close()
        meta = load_chip_meta(tmp)
        if meta is not None:
            meta.source = {"path": str(src.absolute()), "format": reader.format, "mapping": file, "raw_mapping": raw,
                           "filled": list(rm.filled), "source_fps": reader.fps, "fps": fps,
                           "resampled": fps != reader.fps, "fingerprint": dataset_fingerprint(src)}
            save_chip_meta(tmp, meta)
    if short:
        log.warning("%s: %d 1-frame episode(s) ingested (source episodes %s): each makes one padded training "
                    "sample", src, len(short), short)
    return IngestReport(Path(out).absolute(), src.absolute(), reader.format, len(reader.episodes), frames, rm.filled,
                        time.perf_counter() - t0, reader.fps, fps, tuple(short))
