"""Isaac-GR00T's ``meta/modality.json``: parse/validate it, and write the one of a chip_vla dataset.

Schema (Isaac-GR00T ``getting_started/LeRobot_compatible_data_schema.md``, ``gr00t/data/schema.py``)::

    {"state":  {"<key>": {"start": int, "end": int, "rotation_type"?: str, "absolute"?: bool,
                          "dtype"?: str, "range"?: [lo, hi], "original_key"?: str}},
     "action": {... same ...},
     "video":  {"<key>": {"original_key": "observation.images.<cam>"}},
     "annotation"?: {"<source>.<type>": {}}}

``start:end`` slices the concatenated ``observation.state`` / ``action`` column (or
``original_key``). Rotation types are GR00T's ``RotationType`` values; their rotations go
through pytorch3d, whose ``matrix_to_rotation_6d`` is the first two **rows** of R and whose
quaternions are (w, x, y, z) — the conventions of :mod:`chip_vla.rotations`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.errors import FormatError, MissingFeatureError, RotationTypeError, ShapeError

EULER_ORDERS = ("rpy", "ryp", "pry", "pyr", "yrp", "ypr")
ROTATION_DIMS: dict[str, int] = {"axis_angle": 3, "quaternion": 4, "rotation_6d": 6, "matrix": 9,
                                 **{f"euler_angles_{o}": 3 for o in EULER_ORDERS}}
ROTATION_TYPES: tuple[str, ...] = tuple(ROTATION_DIMS)
DEFAULT_COLUMN = {"state": C.OBS_STATE, "action": C.ACTION}
TASK_ANNOTATION = "human.action.task_description"


def check_rotation_type(rt: Any, file: str | Path, field: str) -> str:
    if rt not in ROTATION_DIMS:
        raise RotationTypeError(file, field, f"unknown rotation type {rt!r}", f"one of {', '.join(ROTATION_TYPES)}")
    return str(rt)


@dataclass(frozen=True)
class ModalityField:
    """One state/action entry of modality.json."""

    group: str  # "state" | "action"
    key: str
    column: str  # the parquet column it slices
    start: int
    end: int
    rotation_type: str | None = None
    absolute: bool = True

    @property
    def slice(self) -> slice:
        return slice(self.start, self.end)


@dataclass(frozen=True)
class Modality:
    fields: dict[str, ModalityField]  # "state.<key>" / "action.<key>" -> field
    video: dict[str, str]  # "<key>" -> original feature key
    annotation: tuple[str, ...]


def parse_modality(d: Any, file: str | Path, features: dict[str, dict[str, Any]]) -> Modality:
    """Validate a modality.json dict against the dataset's features (info.json)."""
    if not isinstance(d, dict):
        raise FormatError(file, "", f"top level is {type(d).__name__}", "a JSON object with state/action/video")
    fields: dict[str, ModalityField] = {}
    for group in ("state", "action"):
        entries = d.get(group, {})
        if not isinstance(entries, dict):
            raise FormatError(file, group, f"is {type(entries).__name__}", "an object of {start, end, ...} entries")
        for key, e in entries.items():
            name = f"{group}.{key}"
            if not isinstance(e, dict) or not isinstance(e.get("start"), int) or not isinstance(e.get("end"), int):
                raise FormatError(file, name, f"is {e!r}", "an object with integer 'start' and 'end'")
            column = e.get("original_key") or DEFAULT_COLUMN[group]
            if column not in features:
                raise MissingFeatureError(file, f"{name}.original_key", f"names column {column!r}, not in info.json",
                                          f"one of {', '.join(sorted(features))}")
            width = int(features[column]["shape"][0]) if features[column].get("shape") else 1
            if not 0 <= e["start"] < e["end"] <= width:
                raise ShapeError(file, name, f"slices [{e['start']}:{e['end']}] of {column!r} (width {width})",
                                 f"0 <= start < end <= {width}")
            rt = e.get("rotation_type")
            if rt is not None:
                rt = check_rotation_type(rt, file, f"{name}.rotation_type")
                if e["end"] - e["start"] != ROTATION_DIMS[rt]:
                    raise ShapeError(file, name, f"is {rt} over {e['end'] - e['start']} values",
                                     f"{ROTATION_DIMS[rt]} values for {rt}")
            fields[name] = ModalityField(group, key, column, e["start"], e["end"], rt, bool(e.get("absolute", True)))
    video: dict[str, str] = {}
    for key, e in (d.get("video") or {}).items():
        orig = (e or {}).get("original_key") or f"observation.images.{key}"
        if orig not in features:
            raise MissingFeatureError(file, f"video.{key}.original_key", f"names {orig!r}, not in info.json",
                                      f"a video feature ({', '.join(k for k, f in features.items() if f.get('dtype') == 'video')})")
        video[key] = orig
    return Modality(fields, video, tuple((d.get("annotation") or {}).keys()))


def chip_modality() -> dict[str, Any]:
    """modality.json of a chip_vla dataset: one entry per layout field ('.' -> '_' in keys)."""

    def entries(fields: tuple[layout.Field, ...], group: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields:
            e: dict[str, Any] = {"start": f.start, "end": f.stop}
            if f.name.endswith(".rot6d"):
                e["rotation_type"] = "rotation_6d"
            if f.name.endswith(".compliance"):
                e["range"] = [layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX]
            if f.name.endswith((".hand", ".grasp")):
                e["range"] = [0.0, 1.0]
            e["dtype"] = "float32"
            out[f.name.replace(".", "_")] = e
        return out

    return {
        "state": entries(layout.STATE_FIELDS, "state"),
        "action": entries(layout.ACTION_FIELDS, "action"),
        "video": {cam: {"original_key": key} for cam, key in zip(C.CAMERA_NAMES, C.OBS_IMAGES, strict=True)},
        "annotation": {TASK_ANNOTATION: {}},
    }
