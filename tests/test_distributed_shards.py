"""Datasets recorded on many workers: per-worker LeRobot v3.0 shards merged by LeRobot's aggregation.

The merged dataset holds every shard episode once with the frames its seed gives, reads with LeRobot
and chip_vla, and resumes like any chip_vla recording; a worker killed mid-shard loses only its
episode in progress; a shard from another chip_vla version or with other features is refused at the
merge, naming the shard. Synthetic episodes (no sim) keep this to about a minute.
"""

from __future__ import annotations

import json
import os
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from chip_vla.data.features import stereo_pair
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.recorder_config import RecorderConfig
from chip_vla.data.shards import STAMP, ShardMismatchError, merge_shards, plan, record_shard, record_sharded
from chip_vla.data.source import EpisodeSpec, as_frame
from chip_vla.data.synthetic import INSTRUCTIONS, SyntheticSource
from chip_vla.runtime.executor import LocalExecutor

FRAMES, SIZE = 8, 32


def _cfg(size: int = SIZE) -> RecorderConfig:
    return RecorderConfig(task_id="synthetic", instruction=INSTRUCTIONS[0], image_size=(size, size),
                          cameras=stereo_pair(size, size), seed=0)


@dataclass(frozen=True)
class KillOnceSource:
    """A synthetic source whose worker kills itself (SIGKILL) at frame 3 of seed ``kill_seed``, once."""

    inner: SyntheticSource
    marker: str
    kill_seed: int

    def __call__(self, spec: EpisodeSpec):
        gen, i = self.inner(spec), 0
        while True:
            try:
                frame = next(gen)
            except StopIteration as stop:
                return stop.value
            if spec.seed == self.kill_seed and i == 3 and not Path(self.marker).exists():
                Path(self.marker).write_text(str(os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)
            yield frame
            i += 1


def _frames_of(source, seed: int) -> dict[str, np.ndarray]:
    fr = [as_frame(f) for f in source(EpisodeSpec(index=0, attempt=seed, seed=seed))]
    return {"action": np.stack([f.action for f in fr]), "state": np.stack([f.state for f in fr])}


def _merged_by_seed(root: Path) -> dict[int, dict[str, np.ndarray]]:
    import pandas as pd

    df = pd.concat([pd.read_parquet(f) for f in sorted((root / "data").rglob("*.parquet"))])
    out = {}
    for e in load_chip_meta(root).episodes:
        rows = df[df["episode_index"] == e.index].sort_values("frame_index")
        out[e.seed] = {"action": np.stack(rows["action"].to_numpy()), "state": np.stack(rows["observation.state"])}
    return out


def test_distributed_shards_merged_by_lerobot_hold_every_episode_and_resume(tmp_path):
    from lerobot.datasets import LeRobotDataset

    from chip_vla.data.commit import repair
    from chip_vla.data.reader import open_dataset
    from chip_vla.data.recorder import record_episodes

    src = SyntheticSource(frames_per_episode=FRAMES, image_size=SIZE)
    out = tmp_path / "ds"
    r = record_sharded(src, out, 4, _cfg(), LocalExecutor(2), shards=2)
    seeds = [s for t in plan(out, src, 4, _cfg(), 2) for s in range(t.config.seed, t.config.seed + t.episodes)]
    assert seeds == [0, 1, 6, 7]  # shard k records from its own seed block (3 x its 2 episodes)
    meta = load_chip_meta(out)
    assert r["episodes"] == 4 and [e.seed for e in meta.episodes] == seeds and [e.index for e in meta.episodes] == \
        [0, 1, 2, 3]
    assert [e.attempt for e in meta.episodes] == seeds and meta.next_attempt == 8
    assert not (tmp_path / "ds.shards").exists() and not list(tmp_path.glob(".ds.merging-*"))
    got = _merged_by_seed(out)
    for s in seeds:  # the frames of each seed, as the source gives them
        want = _frames_of(src, s)
        np.testing.assert_allclose(got[s]["action"], want["action"], atol=1e-6)
        np.testing.assert_allclose(got[s]["state"], want["state"], atol=1e-6)
    ds = LeRobotDataset("chip_vla/local", root=out)
    assert ds.num_episodes == 4 and ds.num_frames == 4 * FRAMES
    assert json.loads((out / "meta/info.json").read_text())["codebase_version"] == "v3.0"
    assert open_dataset(out) is not None and (out / "meta/chip_vla_stats.json").exists()
    assert repair(out) == []  # every file is owned by a committed episode: the merge is a resumable recording
    s = record_episodes(src, out, 5, _cfg(), resume=True)
    assert s.episodes == 5 and load_chip_meta(out).episodes[-1].seed == 8


def test_distributed_worker_killed_mid_shard_loses_only_its_episode_in_progress(tmp_path):
    marker = tmp_path / "killed"
    src = KillOnceSource(SyntheticSource(frames_per_episode=FRAMES, image_size=SIZE), str(marker), kill_seed=7)
    out = tmp_path / "ds"
    pool = LocalExecutor(2, max_retries=1)
    r = record_sharded(src, out, 4, _cfg(), pool, shards=2)
    assert marker.exists() and pool.retries >= 1  # the worker died mid-episode and its shard was resubmitted
    meta = load_chip_meta(out)
    assert [e.seed for e in meta.episodes] == [0, 1, 6, 7] and all(e.length == FRAMES for e in meta.episodes)
    killed = next(d for d in r["shards"] if d["root"].endswith("shard-001"))
    assert killed["episodes"] == 2 and killed["written"] == 1  # seed 6 was committed before the kill, kept
    assert killed["repaired"]  # the interrupted episode's files were removed by the shard's own repair


def _one_shard(root: Path, k: int, size: int = SIZE) -> Path:
    (t,) = [t for t in plan(root.parent / "ds", SyntheticSource(frames_per_episode=FRAMES, image_size=size), 2,
                            _cfg(size), 2) if t.index == k]
    record_shard(t)
    return Path(t.root)


def test_distributed_shard_with_other_features_is_refused_naming_it(tmp_path):
    a, b = _one_shard(tmp_path / "x", 0), _one_shard(tmp_path / "x", 1, size=48)
    with pytest.raises(ShardMismatchError, match="features") as e:
        merge_shards([a, b], tmp_path / "merged")
    assert str(b) in str(e.value) and str(a) in str(e.value)
    assert not (tmp_path / "merged").exists() and not list(tmp_path.glob(".merged.merging-*"))


def test_distributed_shard_from_another_chip_vla_version_is_refused_naming_it(tmp_path):
    a, b = _one_shard(tmp_path / "x", 0), _one_shard(tmp_path / "x", 1)
    stamp = json.loads((b / STAMP).read_text())
    (b / STAMP).write_text(json.dumps({**stamp, "chip_vla_version": "0.0.9"}))
    with pytest.raises(ShardMismatchError, match="chip_vla_version") as e:
        merge_shards([a, b], tmp_path / "merged")
    assert str(b / STAMP) in str(e.value) and "0.0.9" in str(e.value)
    assert not (tmp_path / "merged").exists()
