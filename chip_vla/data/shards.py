"""Datasets recorded on many workers: one LeRobot v3.0 shard per worker, merged by LeRobot's aggregation.

``record_sharded(source, out, n, config, pool, shards=K)`` (``chip-vla collect --shards``):

* shard ``k`` is an ordinary chip_vla recording at ``OUT.shards/shard-<k>`` written *by the worker*
  (:func:`chip_vla.data.recorder.record_episodes`: one committed episode at a time), so on a
  cluster only a small summary travels back, not the frames; ``OUT.shards`` must be on storage
  every worker and the driver see (docs/scale.md). Shard ``k`` records ``n_k`` of the ``n``
  episodes with the seed block ``seed + k * B .. seed + (k + 1) * B - 1`` (``B`` = its attempt
  budget, ``3 * n_k`` or fewer under ``seed_limit``);
* resume: a worker killed mid-shard loses at most its episode in progress; the pool submits the
  shard again (or the next ``--resume`` run does) and the shard's own repair + resume continues it;
* merge: when every shard is done, the shards are checked (same chip_vla version and sidecar
  format, same LeRobot codebase version, fps, robot type and features, same cameras: a mismatch is
  a :class:`ShardMismatchError` naming the shard), merged by ``lerobot.datasets.aggregate.
  aggregate_datasets`` into a temporary folder, given a merged ``meta/chip_vla.json`` (episodes in
  shard order, renumbered; per-episode seeds kept) and stats, and renamed onto ``OUT`` (atomic on
  one file system); the shards are deleted after that.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import chip_vla
from chip_vla.data import features as F
from chip_vla.data.atomic import write_json_atomic
from chip_vla.data.errors import DataError, OutputExistsError
from chip_vla.data.meta import FORMAT_VERSION, ChipMeta, EpisodeRecord, load_chip_meta, save_chip_meta
from chip_vla.data.pool import EpisodePool
from chip_vla.data.recorder_config import RecorderConfig
from chip_vla.data.source import EpisodeSource

STAMP = "chip_vla_shard.json"  # in each shard root: who wrote it (version, format, shard k of K, seed block)


class ShardMismatchError(DataError, ValueError):
    """A shard cannot be merged with the others (another chip_vla version, features, fps, cameras)."""


class ShardLostError(DataError):
    """A shard's worker died on every attempt; its committed episodes are kept for ``--resume``."""


@dataclass(frozen=True)
class ShardTask:
    """What one worker records (picklable)."""

    source: EpisodeSource
    root: str  # the shard's folder (shared storage)
    episodes: int  # episodes this shard should hold
    config: RecorderConfig  # with this shard's seed block
    index: int
    of: int
    base_seed: int  # the whole recording's first seed (attempt numbers in the merge are seed - base_seed)


def shards_dir(out: Path | str) -> Path:
    out = Path(out).absolute()
    return out.with_name(out.name + ".shards")


def plan(out: Path | str, source: EpisodeSource, n: int, config: RecorderConfig, shards: int,
         seed_limit: int | None = None) -> list[ShardTask]:
    """``n`` episodes over ``shards`` shards, each with its own seed block (below ``seed_limit`` if given)."""
    if shards < 1 or n < 1:
        raise ValueError(f"shards and n must be >= 1, got {shards}, {n}")
    shards = min(shards, n)
    counts = [n // shards + (k < n % shards) for k in range(shards)]
    block = max(3 * max(counts), 1) if config.max_attempts is None else config.max_attempts
    if seed_limit is not None:
        block = min(block, (seed_limit - config.seed) // shards)
        if block < max(counts):
            raise ValueError(f"{shards} shards of {max(counts)} episodes need seeds up to "
                             f"{config.seed + shards * max(counts)}, beyond the limit {seed_limit}")
    root = shards_dir(out)
    return [ShardTask(source=source, root=str(root / f"shard-{k:03d}"), episodes=c, index=k, of=shards,
                      config=dataclasses.replace(config, seed=config.seed + k * block, max_attempts=block),
                      base_seed=config.seed)
            for k, c in enumerate(counts)]


def record_shard(t: ShardTask) -> dict[str, Any]:
    """Worker side: record (or resume) one shard; returns a small summary."""
    from chip_vla.data.recorder import record_episodes

    root = Path(t.root)
    resume = root.exists() and (root / "meta/chip_vla.json").exists()
    if not resume:
        shutil.rmtree(root, ignore_errors=True)  # a shard killed before its first commit starts over
    s = record_episodes(t.source, root, t.episodes, t.config, resume=resume)
    write_json_atomic(root / STAMP, {"chip_vla_version": chip_vla.__version__, "format_version": FORMAT_VERSION,
                                     "shard": t.index, "of": t.of, "seed": t.config.seed, "base_seed": t.base_seed})
    return {"root": str(root), "episodes": s.episodes, "written": s.written, "attempts": s.attempts,
            "repaired": list(s.repaired)}


def record_sharded(source: EpisodeSource, out: Path | str, n: int, config: RecorderConfig, pool: EpisodePool, *,
                   shards: int | None = None, resume: bool = False, seed_limit: int | None = None,
                   on_shard: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Record ``n`` episodes as ``shards`` (default ``pool.slots``) shards on ``pool``, then merge them into ``out``."""
    out = Path(out).absolute()
    if out.exists():
        meta = load_chip_meta(out)
        if resume and meta is not None and len(meta.episodes) >= n:
            shutil.rmtree(shards_dir(out), ignore_errors=True)
            return {"merged": str(out), "episodes": len(meta.episodes), "shards": []}
        raise OutputExistsError(out, "", "the output already exists" + (" (a merged recording)" if resume else ""),
                                "a new folder (a merged recording is resumed with --resume and no --shards)")
    if shards_dir(out).exists() and not resume:
        raise OutputExistsError(shards_dir(out), "", "shards of an interrupted recording are there",
                                "--resume to continue them, or delete the folder")
    tasks = plan(out, source, n, config, shards or pool.slots, seed_limit)
    done: list[dict[str, Any]] = []
    try:
        for t in tasks:
            pool.submit(t.index, record_shard, t)
        while pool.in_flight():
            o = pool.wait_one()
            if o.lost:
                raise ShardLostError(tasks[o.key].root, "", f"its worker died {o.attempts} times ({o.reason})",
                                     "the same command with --resume (the shard's committed episodes are kept)")
            done.append(o.value)
            if on_shard is not None:
                on_shard(o.value)
    finally:
        pool.close()
    roots = [Path(t.root) for t in tasks if (load_chip_meta(Path(t.root)) or ChipMeta()).episodes]
    merged = merge_shards(roots, out)
    shutil.rmtree(shards_dir(out), ignore_errors=True)
    return {"merged": str(merged), "episodes": len(load_chip_meta(merged).episodes),
            "shards": sorted(done, key=lambda d: d["root"])}


# ----------------------------------------------------------------------------- merge
def check_shards(shards: list[Path]) -> None:
    """Refuse shards that cannot be one dataset; the error names the shard and the field."""
    from lerobot.datasets.feature_utils import features_equal_for_merge

    ref_info = ref_meta = None
    for i, root in enumerate(shards):
        stamp_path = root / STAMP
        if not stamp_path.exists():
            raise ShardMismatchError(stamp_path, "", "missing", "a shard written by chip_vla.data.shards.record_shard")
        stamp = json.loads(stamp_path.read_text(encoding="utf-8"))
        for key, want in (("chip_vla_version", chip_vla.__version__), ("format_version", FORMAT_VERSION)):
            if stamp.get(key) != want:
                raise ShardMismatchError(stamp_path, key, f"is {stamp.get(key)!r}, this chip_vla merges {want!r}",
                                         f"shards written by chip_vla {chip_vla.__version__} (re-record the shard)")
        info = json.loads((root / "meta/info.json").read_text(encoding="utf-8"))
        meta = load_chip_meta(root)
        if meta is None:
            raise ShardMismatchError(root / "meta/chip_vla.json", "", "missing", "a chip_vla recording")
        if i == 0:
            ref_info, ref_meta = info, meta
            continue
        for key in ("codebase_version", "fps", "robot_type"):
            if info.get(key) != ref_info.get(key):
                raise ShardMismatchError(root / "meta/info.json", key, f"is {info.get(key)!r} but "
                                         f"{ref_info.get(key)!r} in {shards[0]}", "the same value in every shard")
        if not features_equal_for_merge(ref_info["features"], info["features"]):
            diff = sorted(k for k in set(info["features"]) | set(ref_info["features"])
                          if info["features"].get(k, {}).get("shape") != ref_info["features"].get(k, {}).get("shape")
                          or info["features"].get(k, {}).get("dtype") != ref_info["features"].get(k, {}).get("dtype"))
            raise ShardMismatchError(root / "meta/info.json", "features", f"differ from {shards[0]} ({diff or 'names'})",
                                     "shards recorded with the same features (image size, cameras, layout)")
        if meta.to_dict()["cameras"] != ref_meta.to_dict()["cameras"] or meta.fps != ref_meta.fps:
            raise ShardMismatchError(root / "meta/chip_vla.json", "cameras", f"differ from {shards[0]}",
                                     "shards recorded with the same cameras")


def _episode_files(root: Path) -> list[list[str]]:
    """Per merged episode (in order), the data and video files that hold it."""
    import pandas as pd

    info = json.loads((root / "meta/info.json").read_text(encoding="utf-8"))
    eps = pd.concat([pd.read_parquet(f) for f in sorted((root / "meta/episodes").rglob("*.parquet"))])
    vkeys = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    out = []
    for _, e in eps.sort_values("episode_index").iterrows():
        files = [info["data_path"].format(chunk_index=int(e["data/chunk_index"]), file_index=int(e["data/file_index"]))]
        files += [info["video_path"].format(video_key=k, chunk_index=int(e[f"videos/{k}/chunk_index"]),
                                            file_index=int(e[f"videos/{k}/file_index"])) for k in vkeys]
        out.append(files)
    return out


def merge_shards(shards: list[Path], out: Path | str) -> Path:
    """Merge chip_vla shard recordings into a new dataset ``out`` with LeRobot's ``aggregate_datasets`` (atomic)."""
    from lerobot.datasets.aggregate import aggregate_datasets

    from chip_vla.data.commit import metadata_snapshot
    from chip_vla.data.lerobot_v3 import quiet_datasets, scratch_datasets_cache
    from chip_vla.data.stats import write_dataset_stats

    out = Path(out).absolute()
    if out.exists():
        raise OutputExistsError(out, "", "the merge target already exists", "a new folder")
    if not shards:
        raise DataError(shards_dir(out), "", "no shard holds an episode", "at least one committed episode")
    check_shards(shards)
    tmp = out.with_name(f".{out.name}.merging-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with scratch_datasets_cache(), quiet_datasets():
            aggregate_datasets([F.REPO_ID] * len(shards), F.REPO_ID, roots=list(shards), aggr_root=tmp)
        metas = [load_chip_meta(s) for s in shards]
        stamps = [json.loads((s / STAMP).read_text(encoding="utf-8")) for s in shards]
        files = _episode_files(tmp)
        merged = ChipMeta(fps=metas[0].fps, cameras=metas[0].cameras, assists=metas[0].assists,
                          source={"merged_shards": [str(s) for s in shards], "by": "lerobot.datasets.aggregate"})
        for meta, stamp in zip(metas, stamps, strict=True):
            offset = int(stamp["seed"]) - int(stamp["base_seed"])  # the shard's attempt 0 in the whole recording
            for e in meta.episodes:
                i = len(merged.episodes)
                merged.episodes.append(dataclasses.replace(e, index=i, files=files[i],
                                                           attempt=None if e.attempt is None else e.attempt + offset))
            merged.next_attempt = max(merged.next_attempt, offset + meta.next_attempt)
            merged.failures_dropped += meta.failures_dropped
        if len(files) != len(merged.episodes):
            raise DataError(tmp / "meta/episodes", "", f"{len(files)} episodes after aggregation, "
                            f"{len(merged.episodes)} in the shards", "every shard episode once")
        meta_files = sorted(p.relative_to(tmp).as_posix() for p in (tmp / "meta/episodes").rglob("*.parquet"))
        merged.commit = {**metadata_snapshot(tmp), "episode_meta_files": meta_files}
        save_chip_meta(tmp, merged)
        write_dataset_stats(tmp)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


__all__ = ["STAMP", "EpisodeRecord", "ShardLostError", "ShardMismatchError", "ShardTask", "check_shards",
           "merge_shards", "plan", "record_shard", "record_sharded", "shards_dir"]
