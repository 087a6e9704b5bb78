"""The recorder writes LeRobot v3.0 datasets that LeRobot itself reads back, and survives interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.errors import NonFiniteError, OutputExistsError, RangeError, ShapeError
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.reader import open_dataset
from chip_vla.data.recorder import (
    DatasetRecorder,
    EpisodeResult,
    EpisodeSpec,
    RecorderConfig,
    record_episodes,
)
from chip_vla.data.synthetic import INSTRUCTIONS, SyntheticSource

IMG = 32


def _lerobot(root: Path, backend: str = "pyav"):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("chip_vla/local", root=root, video_backend=backend)


def test_dataset_opens_unchanged_in_lerobot_and_frames_match(synthetic_root: Path) -> None:
    ds = _lerobot(synthetic_root)
    reader = open_dataset(synthetic_root)
    meta = load_chip_meta(synthetic_root)
    assert meta is not None
    assert ds.num_episodes == len(reader.episodes) == len(meta.episodes) == 6
    assert ds.fps == C.FPS
    assert ds.meta.features[C.ACTION]["names"] == list(layout.ACTION_NAMES)
    assert ds.meta.features[C.OBS_STATE]["names"] == list(layout.STATE_NAMES)
    src = SyntheticSource(frames_per_episode=24, image_size=IMG, length_jitter=0.4, success_prob=0.7)
    start = 0
    for ep, rec in zip(reader.episodes, meta.episodes, strict=True):
        cols = reader.read_columns(ep, [C.OBS_STATE, C.ACTION, C.EPISODE_SUCCESS])
        assert bool(cols[C.EPISODE_SUCCESS].all()) == rec.success == src.plan(rec.seed).success
        assert ep.length == rec.length == src.plan(rec.seed).length
        left = reader.read_frames(ep, C.OBS_IMAGE_LEFT)
        right = reader.read_frames(ep, C.OBS_IMAGE_RIGHT)
        originals = list(src(EpisodeSpec(rec.index, rec.attempt, rec.seed)))
        for t in (0, ep.length // 2, ep.length - 1):
            item = ds[start + t]
            assert int(item["episode_index"]) == ep.index and int(item["frame_index"]) == t
            np.testing.assert_array_equal(item[C.ACTION].numpy(), cols[C.ACTION][t].astype(np.float32))
            np.testing.assert_array_equal(item[C.OBS_STATE].numpy(), cols[C.OBS_STATE][t].astype(np.float32))
            assert item["task"] == rec.instruction
            for key, ours in ((C.OBS_IMAGE_LEFT, left), (C.OBS_IMAGE_RIGHT, right)):
                theirs = (item[key].numpy().transpose(1, 2, 0) * 255).round()
                # same file, same decoder: equal up to float rounding of LeRobot's [0, 1] scaling
                assert np.abs(theirs - ours[t].astype(float)).max() <= 1.0
            # and the stored frames are the source's frames up to AV1 (crf 30) compression
            err = np.abs(left[t].astype(float) - originals[t].left.astype(float)).mean()
            assert err < 6.0, err
            np.testing.assert_allclose(cols[C.ACTION][t], originals[t].action, atol=1e-6)
        start += ep.length


def test_lerobot_torchcodec_backend_reads_the_same_frames(synthetic_root: Path) -> None:
    pytest.importorskip("torchcodec")
    ds = _lerobot(synthetic_root, backend="torchcodec")
    reader = open_dataset(synthetic_root)
    ep = reader.episodes[1]
    ours = reader.read_frames(ep, C.OBS_IMAGE_RIGHT)
    start = reader.episodes[0].length
    for t in (0, ep.length - 1):
        theirs = (ds[start + t][C.OBS_IMAGE_RIGHT].numpy().transpose(1, 2, 0) * 255).round()
        assert np.abs(theirs - ours[t].astype(float)).mean() < 1.0


def test_refuses_existing_output_without_resume(synthetic_root: Path) -> None:
    with pytest.raises(OutputExistsError):
        DatasetRecorder(synthetic_root, RecorderConfig(instruction="x"))


def _cfg(**kw) -> RecorderConfig:
    return RecorderConfig(instruction="x", image_size=(IMG, IMG), **kw)


@pytest.mark.parametrize("bad, err", [
    ("nan_action", NonFiniteError), ("compliance", RangeError), ("image_shape", ShapeError),
    ("state_shape", ShapeError)])
def test_bad_frame_raises_and_leaves_the_dataset_at_its_last_episode(tmp_path: Path, bad: str, err: type) -> None:
    src = SyntheticSource(frames_per_episode=5, image_size=IMG)
    rec = DatasetRecorder(tmp_path / "d", _cfg())
    rec.record(src(rec.next_spec))

    def broken(spec: EpisodeSpec):
        for k, f in enumerate(src(spec)):
            if k == 3:
                a, s, left = f.action.copy(), f.state.copy(), f.left
                if bad == "nan_action":
                    a[5] = np.nan
                elif bad == "compliance":
                    a[layout.ACTION["right.compliance"]] = 0.2
                elif bad == "image_shape":
                    left = left[:, :-2]
                else:
                    s = s[:40]
                f = type(f)(left, f.right, s, a, f.contact_force, f.assists)
            yield f
        return True

    with pytest.raises(err) as info:
        rec.record(broken(rec.next_spec))
    assert "episode 1, frame 3" in str(info.value) and "expected" in str(info.value)
    rec.close()
    assert len(_lerobot(tmp_path / "d")) == 5
    assert not (tmp_path / "d" / "images").exists()


def test_keep_failures_false_drops_failed_attempts(tmp_path: Path) -> None:
    src = SyntheticSource(frames_per_episode=3, image_size=IMG, success_prob=0.7)
    summary = record_episodes(src, tmp_path / "d", 3, _cfg(keep_failures=False, seed=13, max_attempts=40))
    meta = load_chip_meta(tmp_path / "d")
    assert summary.episodes == 3 and all(e.success for e in meta.episodes)
    expected_fail = sum(not src.plan(13 + a).success for a in range(summary.attempts))
    assert expected_fail > 0  # the seeds chosen include failures
    assert summary.failures_dropped == expected_fail == meta.failures_dropped
    assert summary.attempts == 3 + expected_fail == meta.next_attempt
    assert [e.seed for e in meta.episodes] == [13 + a for a in range(summary.attempts) if src.plan(13 + a).success]


def test_crash_after_lerobot_save_but_before_commit_is_rolled_back(tmp_path: Path) -> None:
    root = tmp_path / "d"
    src = SyntheticSource(frames_per_episode=6, image_size=IMG)
    rec = DatasetRecorder(root, _cfg())
    rec.record(src(rec.next_spec))
    rec.record(src(rec.next_spec))
    # third episode: LeRobot saves and finalizes it (info.json now says 3), then "the process dies"
    spec = rec.begin_episode()
    for f in src(spec):
        rec.add_frame(f)
    rec._ds.save_episode()
    rec._ds.finalize()
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 3
    (root / "images" / "junk").mkdir(parents=True)  # a staging leftover
    del rec
    rec2 = DatasetRecorder(root, _cfg(), resume=True)
    assert rec2.num_episodes == 2 and rec2.repaired
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 2
    assert not (root / "images").exists()
    assert len(_lerobot(root)) == 12
    rec2.record(src(rec2.next_spec))
    rec2.close()
    ds = _lerobot(root)
    assert ds.num_episodes == 3 and len(ds) == 18
    assert [e.attempt for e in load_chip_meta(root).episodes] == [0, 1, 2]


_SLOW_RECORD = """
import sys, time
from chip_vla.data.recorder import RecorderConfig, record_episodes
from chip_vla.data.synthetic import SyntheticSource

class Slow(SyntheticSource):
    def __call__(self, spec):
        for f in SyntheticSource.__call__(self, spec):
            time.sleep(0.02)
            yield f
        return True

record_episodes(Slow(frames_per_episode=20, image_size=32), sys.argv[1], 50,
                RecorderConfig(instruction="slow", image_size=(32, 32)))
"""


def test_kill_during_recording_then_resume(tmp_path: Path) -> None:
    root = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_RECORD, str(root)], env=dict(os.environ),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            meta = load_chip_meta(root) if (root / "meta/chip_vla.json").exists() else None
            if meta is not None and len(meta.episodes) >= 2:
                break
            if proc.poll() is not None:
                pytest.fail(f"recorder exited early: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("recorder made no progress")
        time.sleep(0.25)  # well inside the next episode (20 frames x 20 ms)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    committed = len(load_chip_meta(root).episodes)
    assert committed >= 2
    summary = record_episodes(SyntheticSource(frames_per_episode=20, image_size=IMG), root, committed + 2,
                              RecorderConfig(instruction="slow", image_size=(IMG, IMG)), resume=True)
    assert summary.written == 2 and summary.episodes == committed + 2
    ds = _lerobot(root)
    assert ds.num_episodes == committed + 2 and len(ds) == 20 * (committed + 2)
    meta = load_chip_meta(root)
    assert [e.index for e in meta.episodes] == list(range(committed + 2))
    seeds = [e.seed for e in meta.episodes]
    assert len(set(seeds)) == len(seeds)  # resumed attempts continue the seed sequence
    r = open_dataset(root)
    for ep in r.episodes:  # every episode readable end to end
        assert r.read_frames(ep, C.OBS_IMAGE_LEFT).shape == (20, IMG, IMG, 3)


def test_parallel_workers_record_all_episodes(tmp_path: Path) -> None:
    src = SyntheticSource(frames_per_episode=5, image_size=IMG)
    summary = record_episodes(src, tmp_path / "p", 3, _cfg(seed=5), workers=2)
    meta = load_chip_meta(tmp_path / "p")
    assert summary.episodes == 3 and sorted(e.seed for e in meta.episodes) == [5, 6, 7]
    for e in meta.episodes:
        assert e.instruction == INSTRUCTIONS[src.plan(e.seed).task]


class _NewestFirstPool:
    """A pool whose tasks finish newest-first: the order a slow first episode gives a real pool."""

    def __init__(self, slots: int) -> None:
        self.slots, self._tasks = slots, []

    def submit(self, key, fn, arg) -> None:
        self._tasks.append((key, fn, arg))

    def in_flight(self) -> int:
        return len(self._tasks)

    def wait_one(self):
        from chip_vla.data.pool import _Done

        key, fn, arg = self._tasks.pop()
        return _Done(key, fn(arg))

    def close(self) -> None:
        self._tasks.clear()


def test_parallel_collection_writes_the_sequential_runs_episodes_whatever_order_they_finish(tmp_path: Path) -> None:
    src = SyntheticSource(frames_per_episode=4, image_size=IMG, success_prob=0.6)
    seq = record_episodes(src, tmp_path / "seq", 4, _cfg(seed=3, keep_failures=False))
    par = record_episodes(src, tmp_path / "par", 4, _cfg(seed=3, keep_failures=False), workers=2, executor=_NewestFirstPool(2))
    a, b = load_chip_meta(tmp_path / "seq").episodes, load_chip_meta(tmp_path / "par").episodes
    assert seq.failures_dropped > 0  # the source fails some seeds, so dropping is exercised too
    assert [(e.index, e.seed, e.length) for e in a] == [(e.index, e.seed, e.length) for e in b]
    assert (seq.attempts, seq.failures_dropped) == (par.attempts, par.failures_dropped)


def test_source_must_return_a_result(tmp_path: Path) -> None:
    def no_result(spec: EpisodeSpec):
        yield from SyntheticSource(frames_per_episode=3, image_size=IMG)(spec)

    def returns_result(spec: EpisodeSpec):
        yield from SyntheticSource(frames_per_episode=3, image_size=IMG)(spec)
        return EpisodeResult(success=False, instruction="custom", info={"failure_mode": "timeout"})

    rec = DatasetRecorder(tmp_path / "r", _cfg())
    with pytest.raises(TypeError, match="must return"):
        rec.record(no_result(rec.next_spec))
    r, res = rec.record(returns_result(rec.next_spec))
    rec.close()
    assert r is not None and r.instruction == "custom" and r.info == {"failure_mode": "timeout"} and not r.success
    assert load_chip_meta(tmp_path / "r").episodes[0].info == {"failure_mode": "timeout"}


def test_resume_refuses_a_different_image_size_or_fps(tmp_path: Path) -> None:
    src = SyntheticSource(frames_per_episode=3, image_size=IMG)
    record_episodes(src, tmp_path / "d", 1, _cfg())
    with pytest.raises(ShapeError, match="same image size"):
        DatasetRecorder(tmp_path / "d", RecorderConfig(instruction="x", image_size=(64, 64)), resume=True)
    with pytest.raises(ShapeError, match="same fps"):
        DatasetRecorder(tmp_path / "d", RecorderConfig(instruction="x", fps=30), resume=True)
