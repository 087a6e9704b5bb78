"""Readers on a LeRobot v3.0 dataset written the usual LeRobot way (many episodes per data and video file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chip_vla import constants as C
from chip_vla.data import features as F
from chip_vla.data.lerobot_v3 import V3Reader
from chip_vla.data.reader import open_dataset
from chip_vla.data.recorder import EpisodeSpec
from chip_vla.data.synthetic import SyntheticSource
from chip_vla.data.training import ChunkDataset

LENGTHS = (9, 14, 11)


@pytest.fixture(scope="module")
def shared_files_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three episodes in one LeRobot session: one data file, one (concatenated) video per camera."""
    from lerobot.datasets import LeRobotDataset

    root = tmp_path_factory.mktemp("shared") / "ds"
    ds = LeRobotDataset.create(F.REPO_ID, C.FPS, F.chip_features(32, 32), root=root, use_videos=True)
    for e, n in enumerate(LENGTHS):
        src = SyntheticSource(frames_per_episode=n, image_size=32)
        for f in src(EpisodeSpec(e, e, 40 + e)):
            ds.add_frame({C.OBS_IMAGE_LEFT: f.left, C.OBS_IMAGE_RIGHT: f.right,
                          C.OBS_STATE: f.state.astype(np.float32), C.ACTION: f.action.astype(np.float32),
                          C.CONTACT_FORCE: f.contact_force.astype(np.float32),
                          C.ASSISTS: f.assists.astype(np.float32), C.EPISODE_SUCCESS: np.array([True]),
                          "task": f"task {e % 2}"})
        ds.save_episode()
    ds.finalize()
    return root


def test_episodes_share_files_and_readers_agree(shared_files_root: Path) -> None:
    fast, via_lerobot = V3Reader(shared_files_root), V3Reader(shared_files_root, use_lerobot=True)
    assert fast.episodes == via_lerobot.episodes and fast.tasks == via_lerobot.tasks
    assert [e.length for e in fast.episodes] == list(LENGTHS)
    assert len({e.data_path for e in fast.episodes}) == 1
    assert len({e.videos[C.OBS_IMAGE_LEFT].path for e in fast.episodes}) == 1
    assert fast.episodes[2].videos[C.OBS_IMAGE_LEFT].from_ts > 0


def test_frames_and_rows_of_later_episodes_match_lerobot(shared_files_root: Path) -> None:
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(F.REPO_ID, root=shared_files_root, video_backend="pyav")
    r = open_dataset(shared_files_root)
    start = 0
    for ep in r.episodes:
        cols = r.read_columns(ep, [C.ACTION])
        frames = r.read_frames(ep, C.OBS_IMAGE_LEFT)  # seeks into the shared file
        for t in (0, ep.length - 1):
            item = ds[start + t]
            assert int(item["episode_index"]) == ep.index and int(item["frame_index"]) == t
            np.testing.assert_array_equal(item[C.ACTION].numpy(), cols[C.ACTION][t].astype(np.float32))
            theirs = (item[C.OBS_IMAGE_LEFT].numpy().transpose(1, 2, 0) * 255).round()
            assert np.abs(theirs - frames[t]).max() <= 1.0
        start += ep.length


def test_training_view_on_shared_files(shared_files_root: Path, tmp_path: Path) -> None:
    ds = ChunkDataset(shared_files_root, split="all", image_size=32, cache_dir=tmp_path)
    assert len(ds) == sum(LENGTHS) and sorted(ds.instructions) == ["task 0", "task 1"]
    last_of_first = ds[LENGTHS[0] - 1]
    assert last_of_first["action_is_pad"].sum() == 15  # padding stops at the episode boundary
