"""Relative position targets (config ``relative_positions``): the ranges are those of target − measured,
the ONNX graph adds the measured position back like the torch policy, a bad point name is refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from chip_vla import layout
from chip_vla.model.configuration_chip_vla import ChipVLAConfig, TrainConfig
from chip_vla.model.errors import ConfigError

TINY = dict(image_size=32, image_tokens_per_camera=4, cnn_channels=(8, 8, 8, 8), hidden_size=32, num_heads=2,
            num_layers=2, ff_mult=2, num_future_tokens=2, lang_tokens=1, dropout=0.0, text_encoder="learned",
            learned_text_dim=8, relative_positions=("left_wrist", "right_wrist"))


def test_unknown_point_is_refused_with_the_valid_names() -> None:
    with pytest.raises(ConfigError, match="head, left_wrist, right_wrist"):
        ChipVLAConfig(relative_positions=("left_hand",))


def test_training_ranges_are_those_of_target_minus_measured(synthetic_root: Path, tmp_path: Path) -> None:
    from chip_vla.train.data_bridge import load_training_data

    cfg = ChipVLAConfig(**TINY)
    data = load_training_data([synthetic_root], cfg, TrainConfig(feature_cache=False), cache_dir=tmp_path,
                              progress=False)
    absolute = load_training_data([synthetic_root], ChipVLAConfig(**{**TINY, "relative_positions": ()}),
                                  TrainConfig(feature_cache=False), cache_dir=tmp_path, progress=False)
    d = data.train.chunk_deltas([9, 10, 11, 18, 19, 20], [38, 39, 40, 47, 48, 49])
    lo, hi = np.quantile(d, [0.01, 0.99], axis=0)
    np.testing.assert_allclose(data.stats.action_low[[9, 10, 11, 18, 19, 20]], lo)
    np.testing.assert_allclose(data.stats.action_high[[9, 10, 11, 18, 19, 20]], hi)
    others = [i for i in range(layout.ACTION_DIM) if i not in (9, 10, 11, 18, 19, 20)]
    np.testing.assert_array_equal(data.stats.action_low[others], absolute.stats.action_low[others])
    np.testing.assert_array_equal(data.stats.state_low, absolute.stats.state_low)


def test_onnx_relative_policy_matches_torch_and_follows_the_measured_position(tmp_path: Path) -> None:
    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
    from chip_vla.model.onnx_policy import OnnxPolicy, export_onnx
    from chip_vla.model.processor_chip_vla import NormStats

    rng = np.random.default_rng(0)
    lo_s, lo_a = -rng.random(58) - 0.1, -rng.random(35) - 0.1
    torch.manual_seed(0)
    p = ChipVLAPolicy.create(ChipVLAConfig(**TINY), NormStats(lo_s, -lo_s, lo_a, -lo_a), ["do it"]).eval()
    report = export_onnx(p, tmp_path / "p.onnx")
    assert report["max_abs_diff"] <= 1e-4
    o = OnnxPolicy.load(tmp_path / "p.onnx")
    obs = {"images": rng.integers(0, 256, (2, 3, 32, 32), dtype=np.uint8), "state": np.zeros(58, np.float32),
           "instruction": "do it"}
    noise = np.zeros((1, 16, 35), np.float32)
    a0 = np.asarray(o.predict_action_chunk(obs, noise=noise))
    moved = dict(obs, state=obs["state"].copy())
    moved["state"][38:41] += 0.02  # the measured left wrist 2 cm away
    a1 = np.asarray(o.predict_action_chunk(moved, noise=noise))
    np.testing.assert_allclose(a1, p.predict_action_chunk(moved, noise=torch.from_numpy(noise)).numpy(), atol=1e-4)
    assert not np.allclose(a0[..., 9:12], a1[..., 9:12])
    # with the network's output fixed, decoding puts the relative target on the measured position
    z = torch.zeros(1, 16, 35)
    s = torch.from_numpy(moved["state"])[None]
    shift = p.processor.decode(z, s)[..., 9:12] - p.processor.decode(z, torch.zeros(1, 58))[..., 9:12]
    assert torch.allclose(shift, torch.full_like(shift, 0.02), atol=1e-6)
