"""``meta/chip_vla.json``: what LeRobot's own metadata has no place for.

Per-episode success, seed, instruction and the assists that were on; the cameras'
intrinsics/extrinsics; provenance of ingested data; and the recorder's commit record (a copy
of LeRobot's ``info.json`` / ``stats.json`` / task list and the files of every committed
episode), which is what lets an interrupted recording be repaired and resumed
(:mod:`chip_vla.data.recorder`). The file is replaced atomically after each episode; it is
the commit point of an episode.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from chip_vla.data.atomic import write_json_atomic
from chip_vla.data.errors import FormatError
from chip_vla.data.features import CameraInfo
from chip_vla.provenance import record as provenance_record

SIDECAR_PATH = "meta/chip_vla.json"
STATS_PATH = "meta/chip_vla_stats.json"
FORMAT_VERSION = 1


@dataclass
class EpisodeRecord:
    """One committed episode."""

    index: int
    length: int  # frames
    success: bool
    instruction: str
    task_id: str = ""
    seed: int | None = None
    attempt: int | None = None
    assists: dict[str, bool] = field(default_factory=dict)  # assist -> was on at any frame
    info: dict[str, Any] = field(default_factory=dict)  # source extras (failure_mode, time_s, ...)
    files: list[str] = field(default_factory=list)  # dataset-relative files written for it

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeRecord:
        return cls(**d)


@dataclass
class ChipMeta:
    """Contents of ``meta/chip_vla.json``."""

    format_version: int = FORMAT_VERSION
    fps: int = 20
    cameras: list[CameraInfo] = field(default_factory=list)
    assists: list[str] = field(default_factory=list)  # assist names, order of info.assists
    episodes: list[EpisodeRecord] = field(default_factory=list)
    next_attempt: int = 0  # recorder: attempts made so far (seeds are seed + attempt)
    failures_dropped: int = 0
    source: dict[str, Any] | None = None  # ingest provenance
    commit: dict[str, Any] | None = None  # recorder: LeRobot metadata at the last commit
    # what wrote the dataset (chip_vla.provenance.record: git commit + dirty, constraints.txt hash), set when
    # the dataset is created; None for datasets written before it existed
    provenance: dict[str, Any] | None = field(default_factory=provenance_record)

    @property
    def success_rate(self) -> float | None:
        if not self.episodes:
            return None
        return sum(e.success for e in self.episodes) / len(self.episodes)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = [c.to_dict() for c in self.cameras]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], file: str = SIDECAR_PATH) -> ChipMeta:
        try:
            d = dict(d)
            d["cameras"] = [CameraInfo.from_dict(c) for c in d.get("cameras", [])]
            d["episodes"] = [EpisodeRecord.from_dict(e) for e in d.get("episodes", [])]
            d.setdefault("provenance", None)  # an older file: unknown, not "now"
            return cls(**d)
        except (TypeError, KeyError, ValueError) as e:
            raise FormatError(file, "", f"unreadable chip_vla metadata ({e})",
                              f"the schema of chip_vla.data.meta.ChipMeta (format_version {FORMAT_VERSION})") from None


def load_chip_meta(root: Path) -> ChipMeta | None:
    """The sidecar of ``root``, or None when the dataset has none (not written by chip_vla)."""
    path = Path(root) / SIDECAR_PATH
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(path, "", f"cannot parse JSON ({e})", "a JSON object written by chip_vla") from None
    return ChipMeta.from_dict(d, str(path))


def save_chip_meta(root: Path, meta: ChipMeta) -> None:
    write_json_atomic(Path(root) / SIDECAR_PATH, meta.to_dict())
