"""Ingest edge cases: 1-frame episodes, sources at another frame rate, mapping checked before loading,
errors that name the episode and frame. Sources are written with LeRobot's own API (``LeRobotDataset.create``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from chip_vla import constants as C
from chip_vla import layout, rotations
from chip_vla.data import ingest as ingest_mod
from chip_vla.data.errors import FpsMismatchError, MappingError, NonFiniteError
from chip_vla.data.ingest import ingest
from chip_vla.data.reader import open_dataset

SIZE = 32
MAPPING = {
    "cameras": {"left": "observation.images.cam", "right": "observation.images.cam"},
    "fill_unmapped": "neutral",
    "action": {
        "right_wrist.pos": {"source": "action", "slice": [0, 3]},
        "right_wrist.rot6d": {"source": "action", "slice": [3, 7], "rotation": "quaternion", "quat_order": "xyzw"},
        "right.hand": {"source": "action", "index": 7},
    },
}


def signal(t: np.ndarray) -> tuple[np.ndarray, Rotation, np.ndarray]:
    """The source's smooth position (T, 3), rotation and step-like gripper (T,) at times ``t`` [s]."""
    pos = np.stack([np.sin(2 * t), np.cos(t), 0.1 * t**2], axis=-1)
    rot = Rotation.from_euler("xyz", np.stack([0.8 * np.sin(t), 1.5 * t, 0.3 * t], axis=-1))
    hand = (np.floor(t * 5) % 2).astype(np.float64)  # switches every 0.2 s
    return pos, rot, hand


def make_source(root: Path, fps: int, lengths: list[int], nan_at: tuple[int, int] | None = None) -> Path:
    """A LeRobot v3.0 dataset in foreign conventions, written by LeRobot; image value = 8 x frame index."""
    from lerobot.datasets import LeRobotDataset

    feats = {"observation.state": {"dtype": "float32", "shape": (4,), "names": None},
             "action": {"dtype": "float32", "shape": (8,), "names": None},
             "observation.images.cam": {"dtype": "video", "shape": (SIZE, SIZE, 3),
                                        "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create("lab/foreign", fps, feats, root=root, use_videos=True)
    for e, n in enumerate(lengths):
        t = np.arange(n) / fps
        pos, rot, hand = signal(t)
        action = np.concatenate([pos, rot.as_quat(), hand[:, None]], axis=1).astype(np.float32)  # quat xyzw
        if nan_at is not None and nan_at[0] == e:
            action[nan_at[1], 1] = np.nan
        for i in range(n):
            ds.add_frame({"observation.state": np.full(4, i, np.float32), "action": action[i],
                          "observation.images.cam": np.full((SIZE, SIZE, 3), 8 * i, np.uint8), "task": "wipe it"})
        ds.save_episode()
    ds.finalize()
    return root


def _columns(root: Path) -> list[dict[str, np.ndarray]]:
    r = open_dataset(root)
    return [r.read_columns(e, [C.ACTION, "timestamp"]) for e in r.episodes]


@pytest.fixture(scope="module")
def at_30fps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_source(tmp_path_factory.mktemp("src30") / "ds", 30, [31, 1, 16])


def test_one_frame_episode_is_ingested_with_one_stats_schema(tmp_path: Path) -> None:
    src = make_source(tmp_path / "src", 20, [6, 1, 5])
    rep = ingest(src, tmp_path / "out", MAPPING)
    assert rep.episodes == 3 and rep.short_episodes == (1,) and rep.frames == 12
    r = open_dataset(tmp_path / "out", use_lerobot=True)  # LeRobot reads the merged episode table
    assert [e.length for e in r.episodes] == [6, 1, 5]
    import pyarrow.parquet as pq

    files = sorted((tmp_path / "out/meta/episodes").rglob("*.parquet"))
    assert len(files) == 1
    table = pq.read_table(files[0])
    assert table.schema.field("stats/action/min").type == table.schema.field("stats/action/mean").type
    mins = np.asarray(table.column("stats/action/min").to_pylist()[1])  # the 1-frame episode, float64
    np.testing.assert_allclose(mins[layout.ACTION["right_wrist.pos"]], signal(np.zeros(1))[0][0], atol=1e-6)
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("chip_vla/local", root=tmp_path / "out")
    assert len(ds) == 12 and int(ds[6]["episode_index"]) == 1


def test_30fps_source_is_resampled_to_20hz(at_30fps: Path, tmp_path: Path) -> None:
    rep = ingest(at_30fps, tmp_path / "out", MAPPING)
    assert (rep.source_fps, rep.fps, rep.resampled) == (30, 20, True)
    info = json.loads((tmp_path / "out/meta/info.json").read_text())
    assert info["fps"] == C.FPS
    r = open_dataset(tmp_path / "out")
    assert [e.length for e in r.episodes] == [21, 1, 11]  # 1.0 s, 0 s, 0.5 s of source
    src_cols = _columns(at_30fps)
    for e, cols in enumerate(_columns(tmp_path / "out")):
        tau = cols["timestamp"].reshape(-1).astype(np.float64)
        np.testing.assert_allclose(tau, np.arange(len(tau)) / C.FPS, atol=1e-6)
        pos, rot, hand = signal(tau)
        a = cols[C.ACTION].astype(np.float64)
        # continuous: within linear-interpolation error |f''| h^2 / 8 of the true signal (h = 1/30 s, |f''| <= 4)
        np.testing.assert_allclose(a[:, layout.ACTION["right_wrist.pos"]], pos, atol=4 / 30**2 / 8 + 1e-6)
        # on the timestamps both grids share (every 0.1 s) the source frames come through exactly
        src_a = src_cols[e][C.ACTION]
        shared = np.arange(0, len(tau), 2)
        np.testing.assert_allclose(a[shared][:, layout.ACTION["right_wrist.pos"]], src_a[3 * shared // 2, 0:3], atol=1e-6)
        # rotations: slerp on SO(3) between the source frames (scipy's Slerp as the reference)
        R = rotations.rot6d_to_matrix(a[:, layout.ACTION["right_wrist.rot6d"]])
        src_t = np.arange(len(src_a)) / 30
        src_R = Rotation.from_quat(src_a[:, 3:7].astype(np.float64))
        ref = Slerp(src_t, src_R)(tau).as_matrix() if len(src_a) > 1 else src_R.as_matrix()
        np.testing.assert_allclose(R, ref, atol=1e-5)
        assert np.max(rotations.rotation_angle(R, rot.as_matrix())) < 2e-3  # and close to the true rotation
        # discrete: the nearest source frame, never a blend
        j = np.arange(len(tau))  # tau_j = j / 20 -> source position 1.5 j; a tie (odd j) takes the earlier frame
        near = np.minimum((3 * j) // 2, len(src_a) - 1)
        np.testing.assert_array_equal(a[:, layout.ACTION["right.hand"]][:, 0], src_a[near, 7])
        assert set(np.unique(a[:, layout.ACTION["right.hand"]])) <= {0.0, 1.0}
        # video: the frame at the nearest source timestamp (image value = 8 x source frame index)
        ep = r.episodes[e]
        frames = r.read_frames(ep, C.OBS_IMAGE_LEFT)
        np.testing.assert_allclose(frames.reshape(len(frames), -1).mean(1), 8 * near, atol=3)
    meta = json.loads((tmp_path / "out/meta/chip_vla.json").read_text())
    assert meta["source"]["source_fps"] == 30 and meta["source"]["resampled"] is True


def test_low_fps_source_is_refused_in_one_line_and_keep_fps_ingests_exactly(tmp_path: Path) -> None:
    src = make_source(tmp_path / "src", 10, [5, 3])
    with pytest.raises(FpsMismatchError) as e:
        ingest(src, tmp_path / "out", MAPPING)
    msg = str(e.value)
    assert "fps" in msg and "\n" not in msg and "--keep-fps" in msg
    assert not (tmp_path / "out").exists()
    rep = ingest(src, tmp_path / "kept", MAPPING, keep_fps=True)
    assert (rep.fps, rep.resampled, rep.frames) == (10, False, 8)
    assert json.loads((tmp_path / "kept/meta/info.json").read_text())["fps"] == 10
    for a, b in zip(_columns(src), _columns(tmp_path / "kept"), strict=True):
        np.testing.assert_array_equal(b[C.ACTION][:, layout.ACTION["right_wrist.pos"]], a[C.ACTION][:, 0:3])
    from chip_vla.data.training import ChunkDataset

    with pytest.raises(FpsMismatchError, match="fps"):  # the training view refuses a 10 fps dataset
        ChunkDataset(tmp_path / "kept", split="all", image_size=SIZE, cache_dir=tmp_path / "cache")


def test_bad_mapping_is_refused_before_the_source_is_loaded(at_30fps: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[Path] = []

    def loader(root: Path, use_lerobot: bool = False) -> None:
        calls.append(Path(root))
        raise AssertionError("the source was loaded")

    monkeypatch.setattr(ingest_mod, "open_dataset", loader)
    for bad in ({**MAPPING, "action": {"right_wrist.pos": {"source": "actoin", "slice": [0, 3]}}},
                {**MAPPING, "action": {"right_wrist.pos": {"source": "action", "slice": [0, 4]}}},
                {**MAPPING, "cameras": {"left": "observation.images.cam"}},
                {**MAPPING, "action": {"right_wirst.pos": {"source": "action", "slice": [0, 3]}}}):
        with pytest.raises(MappingError):
            ingest(at_30fps, tmp_path / "out", bad)
    assert calls == [] and not (tmp_path / "out").exists()


def test_bad_value_is_located_by_episode_and_frame(tmp_path: Path) -> None:
    src = make_source(tmp_path / "src", 20, [4, 6], nan_at=(1, 3))
    with pytest.raises(NonFiniteError) as e:
        ingest(src, tmp_path / "out", MAPPING)
    assert "episode 1 frame 3" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()
