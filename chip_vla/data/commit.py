"""The recorder's commit protocol: what belongs to a committed episode, and how to go back to it.

Each episode is one LeRobot write session that writes new files; it is committed by
atomically replacing ``meta/chip_vla.json`` with a record of the episode's files and a copy
of LeRobot's ``info.json`` / ``stats.json`` / task list. :func:`repair` deletes whatever an
interrupted session left (uncommitted data/video/episode-meta files, LeRobot's staging
folders) and restores the committed metadata.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

from chip_vla.data.errors import FormatError
from chip_vla.data.meta import load_chip_meta

log = logging.getLogger(__name__)

PAYLOAD_DIRS = ("data", "videos", "meta/episodes")


def payload_files(root: Path) -> set[str]:
    out: set[str] = set()
    for sub in PAYLOAD_DIRS:
        d = root / sub
        if d.exists():
            out |= {p.relative_to(root).as_posix() for p in d.rglob("*") if p.is_file()}
    return out


def metadata_snapshot(root: Path) -> dict[str, Any]:
    import pandas as pd

    info = json.loads((root / "meta/info.json").read_text(encoding="utf-8"))
    stats_path = root / "meta/stats.json"
    stats = json.loads(stats_path.read_text(encoding="utf-8")) if stats_path.exists() else None
    tasks_path = root / "meta/tasks.parquet"
    tasks: list[str] = []
    if tasks_path.exists():
        df = pd.read_parquet(tasks_path)
        tasks = [str(t) for t in df.sort_values("task_index").index]
    return {"info": info, "stats": stats, "tasks": tasks}


def remove_staging(root: Path) -> list[str]:
    """LeRobot's staging leftovers: PNG frames under images/, temp video dirs (mkdtemp in root)."""
    removed = []
    for p in [root / "images", *root.glob("tmp*")]:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p.relative_to(root).as_posix() + "/")
    return removed


def _episode_meta_files(root: Path) -> list[Path]:
    def key(p: Path) -> tuple[int, int]:
        return int(p.parent.name.split("-")[-1]), int(p.stem.split("-")[-1])

    return sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"), key=key)


def _float_type(t: Any) -> Any:
    import pyarrow as pa

    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        return pa.list_(_float_type(t.value_type))
    return pa.float64() if (pa.types.is_integer(t) or pa.types.is_boolean(t) or pa.types.is_floating(t)) else t


def unify_stats_types(tables: list[Any]) -> list[Any]:
    """One schema for the per-episode metadata tables of a dataset, whatever each episode's length.

    LeRobot 0.6.1 writes a 1-frame episode's ``stats/*/min`` and ``max`` in the feature's own
    dtype (int64, bool) where longer episodes get float64, and no image statistics at all for
    it. Differing ``stats/*`` columns are cast to float64 (which holds those ints and bools
    exactly), and a column an episode lacks is added as nulls ("not computed"); the column
    order is the last table's, then any the others add.
    """
    import pyarrow as pa

    if len(tables) < 2:
        return tables
    names = list(dict.fromkeys(n for t in (tables[-1], *tables) for n in t.schema.names))
    types: dict[str, Any] = {}
    for name in names:
        seen = {t.schema.field(name).type for t in tables if name in t.schema.names}
        types[name] = _float_type(next(iter(seen))) if len(seen) > 1 and name.startswith("stats/") else next(iter(seen))
    out = []
    for t in tables:
        cols = []
        for name in names:
            if name not in t.schema.names:
                cols.append(pa.nulls(len(t), type=types[name]))
            elif t.schema.field(name).type != types[name]:
                cols.append(t.column(name).cast(types[name]))
            else:
                cols.append(t.column(name))
        out.append(pa.table(cols, schema=pa.schema([pa.field(n, types[n]) for n in names])))
    return out


def consolidate_episode_meta(root: Path) -> tuple[str, list[Path]]:
    """Merge all ``meta/episodes`` files into the newest one (atomic replace); returns it and the old ones.

    LeRobot starts a new episode-metadata file on every resume, and re-reading N small files
    costs ~20 ms each; one file keeps re-opening the dataset O(1) in the number of files. The
    caller deletes the old files only after the commit, so a crash leaves either the old or
    the new layout, and :func:`repair` removes the other.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = _episode_meta_files(root)
    target = files[-1]
    if len(files) > 1:
        tables = [pq.read_table(f) for f in files]
        table = pa.concat_tables(unify_stats_types(tables))
        chunk, file = int(target.parent.name.split("-")[-1]), int(target.stem.split("-")[-1])
        for col, val in (("meta/episodes/chunk_index", chunk), ("meta/episodes/file_index", file)):
            i = table.schema.get_field_index(col)
            table = table.set_column(i, col, pa.array([val] * len(table), type=table.schema.field(col).type))
        tmp = target.with_name(f".{target.name}.tmp")
        pq.write_table(table, tmp, compression="snappy")
        os.replace(tmp, target)
    return target.relative_to(root).as_posix(), files[:-1]


def repair(root: Path | str) -> list[str]:
    """Bring a recording back to its last committed episode; returns the removed paths.

    Removes data/video/episode-meta files no committed episode owns, LeRobot's staging
    folders, and restores ``meta/info.json``, ``meta/stats.json`` and ``meta/tasks.parquet``
    from the commit record in ``meta/chip_vla.json``.
    """
    import pandas as pd

    root = Path(root)
    meta = load_chip_meta(root)
    if meta is None or meta.commit is None:
        raise FormatError(root / "meta/chip_vla.json", "commit", "missing",
                          "a dataset written by chip_vla's recorder (it keeps a commit record to resume from)")
    owned = {f for e in meta.episodes for f in e.files} | set(meta.commit.get("episode_meta_files", []))
    removed = remove_staging(root)
    for rel in sorted(payload_files(root) - owned):
        (root / rel).unlink()
        removed.append(rel)
    for sub in PAYLOAD_DIRS:  # drop folders emptied above (deepest first)
        d = root / sub
        if d.exists():
            for p in sorted((q for q in d.rglob("*") if q.is_dir()), key=lambda q: -len(q.parts)):
                with contextlib.suppress(OSError):
                    p.rmdir()
    snap = {k: meta.commit.get(k) for k in ("info", "stats", "tasks")}
    if metadata_snapshot(root) != snap:
        removed.append("meta/info.json, meta/stats.json, meta/tasks.parquet (restored)")
        (root / "meta/info.json").write_text(json.dumps(snap["info"], indent=4), encoding="utf-8")
        stats_path = root / "meta/stats.json"
        if snap["stats"] is None:
            stats_path.unlink(missing_ok=True)
        else:
            stats_path.write_text(json.dumps(snap["stats"], indent=4), encoding="utf-8")
        tasks_path = root / "meta/tasks.parquet"
        if snap["tasks"]:
            pd.DataFrame({"task_index": range(len(snap["tasks"]))},
                         index=pd.Index(snap["tasks"], name="task")).to_parquet(tasks_path)
        else:
            tasks_path.unlink(missing_ok=True)
    if removed:
        log.warning("repaired %s: removed %d uncommitted item(s): %s", root, len(removed), removed)
    return removed
