"""One image path: the frame a policy trains on is the frame it sees in evaluation (issue 16).

Recording path: ``TaskEpisodeSource`` (render at RENDER_SIZE -> policy_pixels to the stored size) ->
lossless video -> ``ChunkDataset`` (decoded-frame cache). Evaluation path: ``PolicyRunner.observation``
(render at RENDER_SIZE -> policy_view). Same scene (seed, frame 0): mean abs diff <= 1/255.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chip_vla import constants as C

TASK, SEED, SIZE = "hold_and_wipe", 7, 96


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from chip_vla.data.recorder import RecorderConfig, record_episodes
    from chip_vla.tasks import load_task
    from chip_vla.tasks.sim_source import TaskEpisodeSource

    task = load_task(TASK)
    src = TaskEpisodeSource(task_id=TASK, image_size=(SIZE, SIZE), time_limit_s=0.15)
    root = tmp_path_factory.mktemp("imgpath") / "ds"
    cfg = RecorderConfig(task_id=TASK, instruction=task.instruction, image_size=(SIZE, SIZE),
                         cameras=src.cameras(), keep_failures=True, seed=SEED)
    record_episodes(src, root, 1, cfg)
    return root


def _eval_view(stored_size: int | None, image_size: int) -> np.ndarray:
    from chip_vla.runtime.rollout import PolicyRunner
    from chip_vla.runtime.serving.policy_protocol import Schema
    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv

    class _Cfg:
        pass

    class _Src:
        config = _Cfg()

    _Src.config.stored_image_size = stored_size
    env = TaskEnv(load_task(TASK))  # what tasks.evaluate builds: default cameras, render on demand
    try:
        obs = env.reset(SEED)
        runner = PolicyRunner(_Src(), Schema(image_size=image_size), "test")
        runner.env = env
        return runner.observation(obs)[C.BATCH_IMAGES]  # (2, 3, S, S)
    finally:
        env.close()


def test_training_frame_equals_evaluation_frame(recorded: Path, tmp_path: Path) -> None:
    from chip_vla.data.training import ChunkDataset

    ds = ChunkDataset(recorded, split="all", image_size=SIZE, cache_dir=tmp_path / "cache", val_fraction=0.0)
    train = ds[0][C.BATCH_IMAGES].numpy().astype(np.float64)  # frame 0 as the trainer sees it
    ev = _eval_view(SIZE, SIZE).astype(np.float64)
    assert train.shape == ev.shape == (2, 3, SIZE, SIZE)
    assert np.abs(train - ev).mean() <= 1.0  # <= 1/255 on the 0..255 scale (measured: 0 with lossless video)


def test_policy_size_other_than_stored_goes_through_the_stored_size(recorded: Path, tmp_path: Path) -> None:
    from chip_vla.data.training import ChunkDataset

    ds = ChunkDataset(recorded, split="all", image_size=64, cache_dir=tmp_path / "cache", val_fraction=0.0)
    train = ds[0][C.BATCH_IMAGES].numpy().astype(np.float64)
    ev = _eval_view(SIZE, 64).astype(np.float64)
    assert np.abs(train - ev).mean() <= 1.0


def test_the_old_paths_differ(recorded: Path) -> None:
    """The check can fail: a direct render at the stored size (the pre-fix recording) is not the eval frame."""
    from chip_vla.runtime.g1 import G1ModelConfig, StereoCameraConfig
    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv

    env = TaskEnv(load_task(TASK), G1ModelConfig(cameras=StereoCameraConfig(width=SIZE, height=SIZE)))
    try:
        env.reset(SEED)
        pair = env.render_stereo()
    finally:
        env.close()
    direct = np.stack([pair[c].transpose(2, 0, 1) for c in C.CAMERA_NAMES]).astype(np.float64)
    ev = _eval_view(SIZE, SIZE).astype(np.float64)
    assert np.abs(direct - ev).mean() > 1.0
