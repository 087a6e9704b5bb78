"""Export to LeRobot v2.1 + modality.json, ingest back, and mapping conversions checked independently."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from test_data_helpers import modality_mapping, tree_hash

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.export import export_v21
from chip_vla.data.ingest import ingest
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.reader import open_dataset
from chip_vla.data.synthetic import SyntheticSource
from chip_vla.data.video import encode_mp4


@pytest.fixture(scope="module")
def exported(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_v21(synthetic_root, tmp_path_factory.mktemp("export") / "v21").out


def _arrays(root: Path) -> list[dict[str, np.ndarray]]:
    r = open_dataset(root)
    return [r.read_columns(e, [C.OBS_STATE, C.ACTION, C.CONTACT_FORCE]) for e in r.episodes]


def test_export_layout_is_v21_with_modality(exported: Path, synthetic_root: Path) -> None:
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["fps"] == C.FPS
    assert info["data_path"] == "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    assert info["features"][C.OBS_IMAGE_LEFT]["info"]["video.fps"] == C.FPS
    eps = [json.loads(line) for line in (exported / "meta/episodes.jsonl").read_text().splitlines()]
    src = open_dataset(synthetic_root)
    assert [e["length"] for e in eps] == [e.length for e in src.episodes]
    for e in eps:
        assert (exported / f"data/chunk-000/episode_{e['episode_index']:06d}.parquet").is_file()
        for key in C.OBS_IMAGES:
            assert (exported / f"videos/chunk-000/{key}/episode_{e['episode_index']:06d}.mp4").is_file()
    mod = json.loads((exported / "meta/modality.json").read_text())
    for f in layout.ACTION_FIELDS:
        e = mod["action"][f.name.replace(".", "_")]
        assert (e["start"], e["end"]) == (f.start, f.stop)
        assert (e.get("rotation_type") == "rotation_6d") == f.name.endswith("rot6d")
    assert mod["action"]["left_compliance"]["range"] == [0.0, 0.05]
    assert mod["video"]["left"]["original_key"] == C.OBS_IMAGE_LEFT
    stats = json.loads((exported / "meta/stats.json").read_text())
    for key in (C.OBS_STATE, C.ACTION):
        assert set(stats[key]) >= {"mean", "std", "min", "max", "q01", "q99"} and len(stats[key]["q99"]) == (
            layout.STATE_DIM if key == C.OBS_STATE else layout.ACTION_DIM)
    import pandas as pd

    df = pd.read_parquet(exported / "data/chunk-000/episode_000000.parquet")
    assert (df["annotation.human.action.task_description"] == df["task_index"]).all()
    assert np.stack(df[C.ACTION]).shape == (len(df), layout.ACTION_DIM)


def test_exported_rot6d_matches_an_independent_rotation_library(exported: Path, synthetic_root: Path) -> None:
    """Exported rot6d = first two rows of R, R from scipy (not chip_vla.rotations) for the known synthetic motion."""
    import pandas as pd

    def rotation_6d_to_matrix(d6: np.ndarray) -> np.ndarray:  # pytorch3d's formula, written out
        a1, a2 = d6[..., :3], d6[..., 3:]
        b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
        b2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
        b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
        return np.stack([b1, b2, np.cross(b1, b2)], axis=-2)

    meta = load_chip_meta(synthetic_root)
    src = SyntheticSource(frames_per_episode=24, image_size=32, length_jitter=0.4)
    for k, rec in enumerate(meta.episodes):
        plan = src.plan(rec.seed)
        df = pd.read_parquet(exported / f"data/chunk-000/episode_{k:06d}.parquet")
        action = np.stack(df[C.ACTION]).astype(np.float64)
        point = "right_wrist" if plan.task == 0 else "left_wrist"
        rot6d = action[:, layout.ACTION[f"{point}.rot6d"]]
        u = np.array([plan.ball(t / C.FPS)[0] for t in range(len(df))])
        R = Rotation.from_euler("z", (u - 0.5)[:, None]).as_matrix()  # (T, 3, 3)
        np.testing.assert_allclose(rot6d, R[:, :2, :].reshape(-1, 6), atol=1e-6)
        np.testing.assert_allclose(rotation_6d_to_matrix(rot6d), R, atol=1e-6)
        assert not np.allclose(rot6d, R[:, :, :2].transpose(0, 2, 1).reshape(-1, 6), atol=1e-3)  # not columns


def test_round_trip_v30_export_v21_ingest_gives_the_same_data(exported: Path, synthetic_root: Path,
                                                             tmp_path: Path) -> None:
    before = tree_hash(exported)
    mapping = tmp_path / "map.yaml"
    mapping.write_text(yaml.safe_dump(modality_mapping()))
    rep = ingest(exported, tmp_path / "back", mapping)
    assert tree_hash(exported) == before  # the source is never modified
    assert rep.episodes == 6 and rep.source_format == "lerobot_v2.1" and rep.filled == ()
    for a, b in zip(_arrays(synthetic_root), _arrays(tmp_path / "back"), strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    ma, mb = load_chip_meta(synthetic_root), load_chip_meta(tmp_path / "back")
    assert [e.success for e in ma.episodes] == [e.success for e in mb.episodes]
    assert [e.instruction for e in ma.episodes] == [e.instruction for e in mb.episodes]
    ra, rb = open_dataset(synthetic_root), open_dataset(tmp_path / "back")
    fa = ra.read_frames(ra.episodes[0], C.OBS_IMAGE_RIGHT).astype(float)
    fb = rb.read_frames(rb.episodes[0], C.OBS_IMAGE_RIGHT).astype(float)
    assert np.abs(fa - fb).mean() < 6.0  # two lossy re-encodes (H.264 crf 18, AV1 crf 30)


def test_ingest_v30_directly_through_lerobot(synthetic_root: Path, tmp_path: Path) -> None:
    before = tree_hash(synthetic_root)
    rep = ingest(synthetic_root, tmp_path / "copy")  # CHIP layout: identity mapping
    assert tree_hash(synthetic_root) == before
    assert rep.source_format == "lerobot_v3.0" and rep.episodes == 6
    for a, b in zip(_arrays(synthetic_root), _arrays(tmp_path / "copy"), strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_lerobot_converts_the_export_back_to_v30(exported: Path, synthetic_root: Path, tmp_path: Path) -> None:
    """LeRobot's own v2.1 -> v3.0 converter accepts the export, and LeRobotDataset reads the result."""
    import shutil

    from lerobot.datasets import LeRobotDataset
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    root = tmp_path / "conv"
    shutil.copytree(exported, root)
    convert_dataset("chip_vla/local", root=root, push_to_hub=False)
    ds = LeRobotDataset("chip_vla/local", root=root, video_backend="pyav")
    ref = _arrays(synthetic_root)
    assert ds.num_episodes == len(ref) and len(ds) == sum(len(a[C.ACTION]) for a in ref)
    i = len(ref[0][C.ACTION]) + 3
    np.testing.assert_allclose(ds[i][C.ACTION].numpy(), ref[1][C.ACTION][3], atol=1e-7)
    assert ds[i][C.OBS_IMAGE_LEFT].shape == (3, 32, 32)


# ----------------------------------------------------------------------------- a foreign dataset
def _write_foreign_v21(root: Path, rng: np.random.Generator, T: int = 12) -> dict:
    """A GR00T-style v2.1 dataset with another layout: right arm first, quaternions (x, y, z, w),
    millimetres, gripper widths and stiffness. Returns the ground truth per episode."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "meta").mkdir(parents=True)
    truth = []
    for ep in range(2):
        q_r = Rotation.random(T, random_state=rng.integers(1 << 30))
        q_l = Rotation.random(T, random_state=rng.integers(1 << 30))
        pos_r, pos_l = rng.uniform(-500, 500, (T, 3)), rng.uniform(-500, 500, (T, 3))  # mm
        width_r, width_l = rng.uniform(0.0, 0.08, T), rng.uniform(0.0, 0.08, T)
        k_r, k_l = rng.uniform(20.0, 1000.0, T), rng.uniform(20.0, 1000.0, T)  # N/m
        joints = rng.normal(size=(T, 29))
        # source action: [right pos(3) quat_xyzw(4) width k | left pos(3) quat_xyzw(4) width k]
        action = np.concatenate([pos_r, q_r.as_quat(), width_r[:, None], k_r[:, None],
                                 pos_l, q_l.as_quat(), width_l[:, None], k_l[:, None]], axis=1)
        state = np.concatenate([joints, np.zeros((T, 1))], axis=1)
        table = pa.table({
            "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.astype(np.float32).ravel()), 30),
            "action": pa.FixedSizeListArray.from_arrays(pa.array(action.astype(np.float32).ravel()), 18),
            "timestamp": pa.array((np.arange(T) / 20).astype(np.float32)),
            "frame_index": pa.array(np.arange(T)), "episode_index": pa.array(np.full(T, ep)),
            "index": pa.array(np.arange(T) + ep * T), "task_index": pa.array(np.zeros(T, dtype=np.int64)),
        })
        (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / f"data/chunk-000/episode_{ep:06d}.parquet")
        for cam in ("ego_left", "ego_right"):
            frames = rng.integers(0, 255, (T, 32, 48, 3), dtype=np.uint8)
            encode_mp4(frames, root / f"videos/chunk-000/observation.images.{cam}/episode_{ep:06d}.mp4", 20)
        truth.append({"action32": action.astype(np.float32).astype(np.float64), "joints": joints.astype(np.float32)})
    vid = {"dtype": "video", "shape": [32, 48, 3], "names": ["height", "width", "channels"], "info": {"video.fps": 20}}
    info = {"codebase_version": "v2.1", "fps": 20, "chunks_size": 1000, "total_episodes": 2,
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": {"observation.images.ego_left": vid, "observation.images.ego_right": vid,
                         "observation.state": {"dtype": "float32", "shape": [30]},
                         "action": {"dtype": "float32", "shape": [18]},
                         "timestamp": {"dtype": "float32", "shape": [1]}, "task_index": {"dtype": "int64", "shape": [1]}}}
    (root / "meta/info.json").write_text(json.dumps(info))
    (root / "meta/episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": i, "tasks": ["wipe it"], "length": T}) + "\n" for i in range(2)))
    (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "wipe it"}) + "\n")
    modality = {"state": {"arm_joints": {"start": 0, "end": 29}},
                "action": {"right_quat": {"start": 3, "end": 7, "rotation_type": "quaternion"},
                           "left_quat": {"start": 12, "end": 16, "rotation_type": "quaternion"}},
                "video": {"ego_left": {"original_key": "observation.images.ego_left"},
                          "ego_right": {"original_key": "observation.images.ego_right"}}}
    (root / "meta/modality.json").write_text(json.dumps(modality))
    return {"episodes": truth}


FOREIGN_MAPPING = """
cameras: {left: video.ego_left, right: observation.images.ego_right}
fill_unmapped: neutral
state:
  joints: {source: state.arm_joints}
action:
  right_wrist.pos:  {source: action, slice: [0, 3], scale: 0.001}
  right_wrist.rot6d: {source: action.right_quat, quat_order: xyzw}
  right.hand:       {source: action, index: 7, convert: gripper_width, open: 0.08, closed: 0.0}
  right.compliance: {source: action, index: 8, convert: stiffness_to_compliance, clip: [0.0, 0.05]}
  left_wrist.pos:   {source: action, slice: [9, 12], scale: 0.001}
  left_wrist.rot6d: {source: action, slice: [12, 16], rotation: quaternion, quat_order: xyzw}
  left.hand:        {source: action, index: 16, convert: gripper_width, open: 0.08, closed: 0.0}
  left.compliance:  {source: action, index: 17, convert: stiffness_to_compliance, clip: [0.0, 0.05]}
  base.height:      {constant: 0.74}
"""


def test_ingest_foreign_layout_with_conversions(tmp_path: Path) -> None:
    src = tmp_path / "foreign"
    truth = _write_foreign_v21(src, np.random.default_rng(0))
    (tmp_path / "map.yaml").write_text(FOREIGN_MAPPING)
    before = tree_hash(src)
    rep = ingest(src, tmp_path / "chip", tmp_path / "map.yaml", image_size=(32, 48))
    assert tree_hash(src) == before
    assert "action.head.pos" in rep.filled and "action.right_wrist.pos" not in rep.filled
    out = _arrays(tmp_path / "chip")
    for got, want in zip(out, truth["episodes"], strict=True):
        a = want["action32"]
        act = got[C.ACTION]
        np.testing.assert_allclose(act[:, layout.ACTION["right_wrist.pos"]], a[:, 0:3] / 1000, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(act[:, layout.ACTION["left_wrist.pos"]], a[:, 9:12] / 1000, rtol=1e-5, atol=1e-7)
        for sl, q in ((layout.ACTION["right_wrist.rot6d"], a[:, 3:7]), (layout.ACTION["left_wrist.rot6d"], a[:, 12:16])):
            R = Rotation.from_quat(q).as_matrix()  # scipy: (x, y, z, w)
            np.testing.assert_allclose(act[:, sl], R[:, :2, :].reshape(-1, 6), atol=1e-6)
        np.testing.assert_allclose(act[:, layout.ACTION["right.hand"]][:, 0], (0.08 - a[:, 7]) / 0.08, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(act[:, layout.ACTION["right.compliance"]][:, 0], np.clip(1 / a[:, 8], 0, 0.05), rtol=1e-5)
        np.testing.assert_allclose(act[:, layout.ACTION["left.compliance"]][:, 0], np.clip(1 / a[:, 17], 0, 0.05), rtol=1e-5)
        np.testing.assert_allclose(act[:, layout.ACTION["head.rot6d"]], np.tile([1, 0, 0, 0, 1, 0], (len(act), 1)))
        np.testing.assert_allclose(act[:, layout.ACTION["base.height"]][:, 0], 0.74, rtol=1e-6)
        np.testing.assert_array_equal(got[C.OBS_STATE][:, layout.STATE_JOINTS], want["joints"])
    r = open_dataset(tmp_path / "chip")
    assert r.image_size() == (32, 48) and r.tasks == ["wipe it"]
