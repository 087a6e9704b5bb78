"""The frozen-encoder feature cache: reused when the key matches, refused (path + --rebuild-cache) when the
encoder / image size differs, rebuilt on request, resumed after a kill, and equal to the encoder's output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from chip_vla.model.configuration_chip_vla import ChipVLAConfig
from chip_vla.train import feature_cache as fcm

CFG = dict(vision_backbone="effnet", image_size=32, image_tokens_per_camera=4, text_encoder="learned")


@pytest.fixture(scope="module")
def ds(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory):
    from chip_vla.data.training import ChunkDataset

    return ChunkDataset(synthetic_root, split="all", image_size=32, val_fraction=0.0,
                        cache_dir=tmp_path_factory.mktemp("frames"))


def _build(ds, cache_dir: Path, copies: int = 2, **kw):
    return fcm.build_or_open(ds, ChipVLAConfig(**{**CFG, **kw}), fcm.FeatureCacheConfig(copies=copies),
                             cache_dir=cache_dir, progress=False)


def test_copy0_is_the_encoder_output_and_a_second_open_computes_nothing(ds, tmp_path: Path, monkeypatch) -> None:
    from chip_vla.model.effnet import EffNetEncoder

    cache = _build(ds, tmp_path)
    assert cache.shape == (ds.num_rows, 2, 2, 4, 112)
    enc = EffNetEncoder(4, 2, 32)
    with torch.no_grad():
        ref = enc(torch.from_numpy(ds.images_at(5).astype(np.float32) / 255)).numpy()  # (2, 4, 112)
    np.testing.assert_allclose(cache.get(5, 0).astype(np.float32), ref, rtol=2e-2, atol=2e-2)
    assert not np.allclose(cache.get(5, 1), cache.get(5, 0), atol=1e-3)  # the augmented copy differs

    def boom(*a, **k):
        raise AssertionError("the encoder ran again")

    monkeypatch.setattr(fcm, "_Encoder", boom)
    again = _build(ds, tmp_path)
    np.testing.assert_array_equal(again.get(5, 1), cache.get(5, 1))


@pytest.mark.parametrize("change", [dict(image_size=64), dict(effnet_stage=3)])
def test_another_encoder_or_size_is_refused_with_the_path_and_the_fix(ds, tmp_path: Path, change) -> None:
    _build(ds, tmp_path)
    from chip_vla.data.training import ChunkDataset

    other = ds if "image_size" not in change else ChunkDataset(ds.episodes[0].root, split="all", image_size=64,
                                                               val_fraction=0.0, cache_dir=tmp_path / "f64")
    with pytest.raises(fcm.FeatureCacheError, match=r"features\.json.*--rebuild-cache"):
        _build(other, tmp_path, **change)
    rebuilt = fcm.build_or_open(other, ChipVLAConfig(**{**CFG, **change}), fcm.FeatureCacheConfig(copies=2),
                                cache_dir=tmp_path, rebuild=True, progress=False)
    assert rebuilt.shape[0] == other.num_rows


def test_a_killed_build_resumes_to_the_same_bytes(ds, tmp_path: Path) -> None:
    full = np.array(_build(ds, tmp_path / "a").array())
    cache = _build(ds, tmp_path / "b")
    meta_path = cache.path.with_name("features.json")
    meta = json.loads(meta_path.read_text())
    assert ds.num_rows > fcm.BLOCK_ROWS
    meta.update(done_rows=fcm.BLOCK_ROWS, complete=False)  # as if killed after the first block
    meta_path.write_text(json.dumps(meta))
    mm = np.memmap(cache.path, dtype=np.float16, mode="r+", shape=cache.shape)
    mm[fcm.BLOCK_ROWS:] = 0
    mm.flush()
    del mm
    resumed = _build(ds, tmp_path / "b")
    np.testing.assert_array_equal(np.array(resumed.array()), full)
    assert json.loads(meta_path.read_text())["complete"] is True


def test_training_view_draws_copies_as_a_function_of_sample_and_epoch(ds, tmp_path: Path) -> None:
    from chip_vla import constants as C
    from chip_vla.train.sampler import StreamBatchSampler

    cache = _build(ds, tmp_path, copies=4)
    view = fcm.FeatureView(ds, cache, augment_copies=True)
    n = len(view)
    keys = StreamBatchSampler(n, 8, seed=0, start_step=0, end_step=3 * n // 8, tag_epochs=True).indices(0, 3 * n)
    assert max(keys) >= 2 * n  # epochs are tagged
    a = [view[k][C.BATCH_IMAGE_FEATURES] for k in keys[:16]]
    b = [view[k][C.BATCH_IMAGE_FEATURES] for k in keys[:16]]  # as a resumed run reads them
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    per_epoch = {torch.equal(view[i][C.BATCH_IMAGE_FEATURES], view[i + n][C.BATCH_IMAGE_FEATURES]) for i in range(20)}
    assert False in per_epoch  # another epoch may read another augmented copy
    assert "images" not in view[0]  # no image read in the feature view
