"""What ``chip-vla inspect`` reports about a dataset: size, cameras, features, tasks, stats, demo success."""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.reader import open_dataset


@dataclass(frozen=True)
class DatasetSummary:
    root: str
    format: str
    fps: int
    episodes: int
    frames: int
    episode_length: tuple[int, float, int]  # min, mean, max [frames]
    cameras: list[dict[str, Any]]  # key, height, width, codec
    features: list[dict[str, Any]]  # name, dtype, shape
    tasks: list[tuple[str, int]]  # instruction, episodes
    chip_layout: bool
    success_rate: float | None  # fraction of successful demos (None: unknown)
    successes: int | None
    assists: dict[str, float] = field(default_factory=dict)  # assist -> fraction of episodes where it was on
    field_stats: list[dict[str, Any]] = field(default_factory=list)  # per CHIP field / numeric feature: min, max, mean
    modality: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarize(root: Path | str, with_stats: bool = True) -> DatasetSummary:
    r = open_dataset(root)
    try:
        r.check_chip_schema()
        chip = True
    except Exception:  # noqa: BLE001 - a foreign dataset is summarised generically
        chip = False
    lengths = [e.length for e in r.episodes] or [0]
    cams = []
    for key in r.video_keys:
        h, w = r.image_size(key)
        cams.append({"key": key, "height": h, "width": w,
                     "codec": (r.features[key].get("info") or {}).get("video.codec")})
    feats = [{"name": k, "dtype": f.get("dtype"), "shape": list(f.get("shape") or [])} for k, f in r.features.items()]
    task_counts: Counter[str] = Counter(e.tasks[0] if e.tasks else "?" for e in r.episodes)
    meta = load_chip_meta(r.root)
    success_rate = successes = None
    assists: dict[str, float] = {}
    if meta is not None and meta.episodes:
        successes = sum(e.success for e in meta.episodes)
        success_rate = successes / len(meta.episodes)
        for name in meta.assists:
            assists[name] = float(np.mean([e.assists.get(name, False) for e in meta.episodes]))
    numeric = [k for k, f in r.features.items()
               if f.get("dtype") in ("float32", "float64") and len(f.get("shape") or []) == 1]
    stats: list[dict[str, Any]] = []
    if with_stats and r.episodes:
        keys = numeric + ([C.EPISODE_SUCCESS] if C.EPISODE_SUCCESS in r.features and meta is None else [])
        cols = [r.read_columns(e, keys) for e in r.episodes]
        if C.EPISODE_SUCCESS in keys:
            ok = [bool(np.asarray(c[C.EPISODE_SUCCESS]).all()) for c in cols]
            successes, success_rate = sum(ok), sum(ok) / len(ok)
        allv = {k: np.concatenate([c[k] for c in cols]).reshape(sum(lengths), -1) for k in numeric}
        if chip:
            for group, key, fields in (("action", C.ACTION, layout.ACTION_FIELDS), ("state", C.OBS_STATE, layout.STATE_FIELDS)):
                for f in fields:
                    x = allv[key][:, f.slice]
                    stats.append({"field": f"{group}.{f.name}", "min": float(x.min()), "max": float(x.max()),
                                  "mean": float(x.mean())})
        for k in numeric:
            if chip and k in (C.ACTION, C.OBS_STATE):
                continue
            x = allv[k]
            stats.append({"field": k, "min": float(x.min()), "max": float(x.max()), "mean": float(x.mean())})
    return DatasetSummary(root=str(r.root), format=r.format, fps=r.fps, episodes=len(r.episodes),
                          frames=int(sum(e.length for e in r.episodes)),
                          episode_length=(min(lengths), float(np.mean(lengths)), max(lengths)), cameras=cams,
                          features=feats, tasks=sorted(task_counts.items(), key=lambda kv: -kv[1]), chip_layout=chip,
                          success_rate=success_rate, successes=successes, assists=assists, field_stats=stats,
                          modality=r.modality is not None)


def format_summary(s: DatasetSummary) -> str:
    lines = [f"{s.root}  [{s.format}{', modality.json' if s.modality else ''}{', CHIP layout' if s.chip_layout else ''}]",
             f"episodes {s.episodes}   frames {s.frames}   fps {s.fps}   "
             f"duration {s.frames / max(s.fps, 1):.1f} s   episode length min/mean/max "
             f"{s.episode_length[0]}/{s.episode_length[1]:.1f}/{s.episode_length[2]} frames",
             "demo success rate " + (f"{s.success_rate:.1%} ({s.successes}/{s.episodes})"
                                     if s.success_rate is not None else "unknown")]
    if s.assists:
        lines.append("assists on in " + ", ".join(f"{k} {v:.0%}" for k, v in s.assists.items()) + " of episodes")
    lines.append("cameras:")
    lines += [f"  {c['key']:<28} {c['height']}x{c['width']}  {c['codec']}" for c in s.cameras]
    lines.append("features:")
    lines += [f"  {f['name']:<28} {str(f['dtype']):<8} {tuple(f['shape'])}" for f in s.features]
    lines.append("tasks (episodes):")
    lines += [f"  {n:>5}  {t}" for t, n in s.tasks]
    if s.field_stats:
        lines.append(f"stats {'field':<34} {'min':>10} {'max':>10} {'mean':>10}")
        lines += [f"      {d['field']:<34} {d['min']:>10.4g} {d['max']:>10.4g} {d['mean']:>10.4g}" for d in s.field_stats]
    return "\n".join(lines)
