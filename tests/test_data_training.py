"""The training view: shapes, chunk padding, episode split, statistics, frame cache, several roots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data.reader import open_dataset
from chip_vla.data.stats import DatasetStats, compute_stats
from chip_vla.data.synthetic import make_synthetic_dataset
from chip_vla.data.training import ChunkDataset, split_episodes

SIZE = 24  # training resolution != stored 32 px, so the cache resizes


@pytest.fixture(scope="module")
def second_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp("data2") / "second", n_episodes=3, frames_per_episode=10,
                                  image_size=32, seed=100)


def _ds(root, tmp_path: Path, **kw) -> ChunkDataset:
    kw.setdefault("image_size", SIZE)
    return ChunkDataset(root, cache_dir=tmp_path / "cache", **kw)


def test_sample_keys_shapes_and_types(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="all")
    x = ds[0]
    assert x[C.BATCH_IMAGES].shape == (2, 3, SIZE, SIZE) and x[C.BATCH_IMAGES].dtype == torch.uint8
    assert x[C.BATCH_STATE].shape == (layout.STATE_DIM,) and x[C.BATCH_STATE].dtype == torch.float32
    assert x[C.BATCH_ACTION].shape == (C.CHUNK, layout.ACTION_DIM) and x[C.BATCH_ACTION].dtype == torch.float32
    assert x[C.BATCH_ACTION_PAD].shape == (C.CHUNK,) and x[C.BATCH_ACTION_PAD].dtype == torch.bool
    assert isinstance(x[C.BATCH_INSTRUCTION], str) and x[C.BATCH_INSTRUCTION] in ds.instructions
    assert ds.instructions[x[C.BATCH_TASK_INDEX]] == x[C.BATCH_INSTRUCTION]
    assert x[C.BATCH_EMBODIMENT] == 0
    assert len(ds) == sum(e.length for e in open_dataset(synthetic_root).episodes)


def test_chunks_are_the_next_actions_padded_with_the_last(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="all", chunk=16)
    reader = open_dataset(synthetic_root)
    i = 0
    for ep in reader.episodes:
        cols = reader.read_columns(ep, [C.OBS_STATE, C.ACTION])
        for t in range(ep.length):
            x = ds[i + t]
            want_idx = np.minimum(np.arange(t, t + 16), ep.length - 1)
            np.testing.assert_array_equal(x[C.BATCH_ACTION].numpy(), cols[C.ACTION][want_idx].astype(np.float32))
            np.testing.assert_array_equal(x[C.BATCH_ACTION_PAD].numpy(), np.arange(t, t + 16) >= ep.length)
            np.testing.assert_array_equal(x[C.BATCH_STATE].numpy(), cols[C.OBS_STATE][t].astype(np.float32))
        i += ep.length
    assert ds[i - 1][C.BATCH_ACTION_PAD].sum() == 15  # last frame: only itself is real


def test_images_come_from_the_cache_equal_to_decoded_frames(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="all")
    reader = open_dataset(synthetic_root)
    ep = reader.episodes[2]
    start = sum(e.length for e in reader.episodes[:2])
    left = reader.read_frames(ep, C.OBS_IMAGE_LEFT, size=(SIZE, SIZE))
    right = reader.read_frames(ep, C.OBS_IMAGE_RIGHT, size=(SIZE, SIZE))
    for t in (0, ep.length - 1):
        img = ds[start + t][C.BATCH_IMAGES].numpy()
        np.testing.assert_array_equal(img[0], left[t].transpose(2, 0, 1))
        np.testing.assert_array_equal(img[1], right[t].transpose(2, 0, 1))
    assert ds.cache_bytes == len(ds) * 2 * 3 * SIZE * SIZE
    # a second view reuses the cache file instead of decoding again
    mtime = ds.caches[0].path.stat().st_mtime_ns
    ds2 = _ds(synthetic_root, tmp_path, split="val")
    assert ds2.caches[0].path == ds.caches[0].path and ds2.caches[0].path.stat().st_mtime_ns == mtime


def test_split_is_by_episode_seeded_and_disjoint(synthetic_root: Path, tmp_path: Path) -> None:
    train = _ds(synthetic_root, tmp_path, split="train", val_fraction=0.34, seed=1)
    val = _ds(synthetic_root, tmp_path, split="val", val_fraction=0.34, seed=1)
    tr = {e.episode_index for e in train.episodes if e.split == "train"}
    va = {e.episode_index for e in val.episodes if e.split == "val"}
    assert tr.isdisjoint(va) and tr | va == set(range(6)) and len(va) == 2
    assert len(train) + len(val) == sum(e.length for e in train.episodes)
    assert train.num_episodes == 4 and val.num_episodes == 2
    assert train.instructions == val.instructions  # task indices agree between the splits
    masks = {tuple(split_episodes(6, 0.34, s)) for s in range(8)}
    assert len(masks) > 1  # the seed matters
    assert split_episodes(6, 0.34, 3).tolist() == split_episodes(6, 0.34, 3).tolist()
    assert split_episodes(10, 0.01, 0).sum() == 1  # a non-zero fraction keeps at least one episode


def test_stats_fixed_ranges_and_quantiles(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="train")
    reader = open_dataset(synthetic_root)
    acts = np.concatenate([reader.read_columns(e, [C.ACTION])[C.ACTION] for e in reader.episodes])
    sts = np.concatenate([reader.read_columns(e, [C.OBS_STATE])[C.OBS_STATE] for e in reader.episodes])
    s = ds.stats
    np.testing.assert_allclose(s.action.low[layout.ACTION_COMPLIANCE], [0.0, 0.0])
    np.testing.assert_allclose(s.action.high[layout.ACTION_COMPLIANCE], [0.05, 0.05])
    np.testing.assert_allclose(s.action.low[layout.ACTION_HANDS], [0.0, 0.0])
    np.testing.assert_allclose(s.action.high[layout.ACTION_HANDS], [1.0, 1.0])
    for f in layout.ACTION_FIELDS:
        if f.name.endswith("rot6d"):
            assert np.all(s.action.low[f.slice] == -1) and np.all(s.action.high[f.slice] == 1)
    np.testing.assert_array_equal(s.state.low[layout.STATE_GRASP], [0, 0])
    # free dims: q01 / q99 of all frames (float32 as stored)
    free = layout.ACTION["base.vx"]
    np.testing.assert_allclose(s.action.low[free], np.quantile(acts[:, free].astype(np.float32), 0.01), rtol=1e-5)
    np.testing.assert_allclose(s.action.high[free], np.quantile(acts[:, free].astype(np.float32), 0.99), rtol=1e-5)
    np.testing.assert_allclose(s.state.low[0:3], np.quantile(sts[:, 0:3].astype(np.float32), 0.01, axis=0),
                               rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s.action.mean, acts.mean(axis=0), atol=1e-6)
    # rot6d passes through normalisation unchanged; compliance 0.05 maps to +1
    x = acts[:5]
    y = s.normalize("action", x)
    np.testing.assert_allclose(y[:, 3:9], x[:, 3:9])
    assert np.allclose(s.normalize("action", np.full(35, 0.05))[27:29], 1.0)
    np.testing.assert_allclose(s.unnormalize("action", y), x, atol=1e-9)
    mm = compute_stats(sts, acts, "minmax")
    np.testing.assert_allclose(mm.action.low[free], acts[:, free].min())
    np.testing.assert_allclose(mm.action.low[27:29], [0, 0])


def test_stats_save_load_round_trip_and_saved_with_dataset(synthetic_root: Path, tmp_path: Path) -> None:
    s = _ds(synthetic_root, tmp_path, split="all").stats
    s.save(tmp_path / "stats.json")
    t = DatasetStats.load(tmp_path / "stats.json")
    for kind in ("state", "action"):
        for k in ("low", "high", "mean", "std", "min", "max", "q01", "q99"):
            np.testing.assert_array_equal(getattr(getattr(t, kind), k), getattr(getattr(s, kind), k))
    saved = DatasetStats.load(synthetic_root / "meta/chip_vla_stats.json")  # written by the recorder
    np.testing.assert_allclose(saved.action.low, s.action.low, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(saved.state.high, s.state.high, rtol=1e-5, atol=1e-7)


def test_several_roots_concatenate(synthetic_root: Path, second_root: Path, tmp_path: Path) -> None:
    a = _ds(synthetic_root, tmp_path, split="all")
    b = _ds(second_root, tmp_path, split="all")
    ab = _ds([synthetic_root, second_root], tmp_path, split="all")
    assert len(ab) == len(a) + len(b)
    assert set(ab.instructions) == set(a.instructions) | set(b.instructions)
    x, y = ab[len(a) + 3], b[3]
    assert x[C.BATCH_INSTRUCTION] == y[C.BATCH_INSTRUCTION]
    assert ab.instructions[x[C.BATCH_TASK_INDEX]] == x[C.BATCH_INSTRUCTION]
    for k in (C.BATCH_IMAGES, C.BATCH_STATE, C.BATCH_ACTION, C.BATCH_ACTION_PAD):
        assert torch.equal(x[k], y[k])
    val = _ds([synthetic_root, second_root], tmp_path, split="val", val_fraction=0.34)
    assert {e.root for e in val.episodes if e.split == "val"} == {synthetic_root, second_root}


def test_dataloader_with_workers_collates(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="all")
    dl = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=2, shuffle=True)
    batch = next(iter(dl))
    assert batch[C.BATCH_IMAGES].shape == (8, 2, 3, SIZE, SIZE)
    assert batch[C.BATCH_ACTION].shape == (8, C.CHUNK, layout.ACTION_DIM)
    assert len(batch[C.BATCH_INSTRUCTION]) == 8 and batch[C.BATCH_TASK_INDEX].shape == (8,)


def test_model_processor_accepts_the_stats(synthetic_root: Path, tmp_path: Path) -> None:
    proc_mod = pytest.importorskip("chip_vla.model.processor_chip_vla")
    s = _ds(synthetic_root, tmp_path, split="all").stats
    ns = proc_mod.NormStats.from_dataset_stats(s)
    np.testing.assert_array_equal(ns.action_high, s.action.high)


def test_chunk_deltas_are_every_samples_chunk_minus_its_state(synthetic_root: Path, tmp_path: Path) -> None:
    ds = _ds(synthetic_root, tmp_path, split="train", chunk=4)
    a_cols, s_cols = [9, 10, 11], [38, 39, 40]  # left wrist target pos - measured left wrist pos
    d = ds.chunk_deltas(a_cols, s_cols).reshape(ds.num_rows, 4, 3)
    full = _ds(synthetic_root, tmp_path, split="all", chunk=4)  # rows of both splits, like the statistics
    for g in (0, 7, full.num_rows - 1):
        x = full[g]
        want = x[C.BATCH_ACTION].numpy()[:, a_cols] - x[C.BATCH_STATE].numpy()[s_cols]
        np.testing.assert_allclose(d[g], want, atol=1e-6)
    with pytest.raises(ValueError, match="differ in length"):
        ds.chunk_deltas([9, 10], [38])


def test_pause_mask_keeps_the_first_frame_of_each_pause_within_episodes() -> None:
    from chip_vla.data.training import pause_mask

    n = 12
    action = np.cumsum(np.ones((n, layout.ACTION_DIM)), axis=0)  # moving every frame
    state = np.cumsum(np.ones((n, layout.STATE_DIM)), axis=0)
    action[3:7], state[3:7] = action[3], state[3]  # frames 3..6 identical: a pause
    action[8:], state[8:] = action[8], state[8]  # 8..11 identical too, but episode 2 starts at 9
    ep_end = np.r_[np.full(9, 9), np.full(3, 12)]
    dropped = pause_mask(state, action, ep_end)
    assert np.flatnonzero(dropped).tolist() == [4, 5, 10]  # 3 (first of its pause), 6 (moves on) and 9 stay
    state[5, layout.STATE_POSES.start] += 0.01  # the robot moved in the middle: no longer a pause there
    assert np.flatnonzero(pause_mask(state, action, ep_end)).tolist() == [10]


def test_dropped_pauses_are_no_samples_and_chunks_skip_them(synthetic_root: Path, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    import chip_vla.data.training as T

    full = _ds(synthetic_root, tmp_path, split="all", chunk=8)
    drop = np.zeros(full.num_rows, dtype=bool)
    drop[[3, 4, 5]] = True
    monkeypatch.setattr(T, "pause_mask", lambda s, a, e: drop)
    ds = _ds(synthetic_root, tmp_path, split="all", chunk=8, drop_pauses=True)
    assert len(ds) == len(full) - 3 and ds.num_dropped_pauses == 3
    assert [ds.row(i) for i in range(4)] == [0, 1, 2, 6]
    reader = open_dataset(synthetic_root)
    acts = reader.read_columns(reader.episodes[0], [C.ACTION])[C.ACTION].astype(np.float32)
    np.testing.assert_array_equal(ds[2][C.BATCH_ACTION].numpy(), acts[[2, 6, 7, 8, 9, 10, 11, 12]])
    np.testing.assert_array_equal(ds[3][C.BATCH_ACTION].numpy(), full[6][C.BATCH_ACTION].numpy())
    assert ds.stats.action.count == full.stats.action.count  # statistics still cover every frame
