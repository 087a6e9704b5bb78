"""The frozen pretrained encoder: every wheel tensor mapped (strict), none left at init; ONNX parity; no
encoder weights in checkpoints; a token grid that does not fit is one ConfigError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from chip_vla.model.configuration_chip_vla import ChipVLAConfig
from chip_vla.model.effnet import (
    EffNetEncoder,
    _timm_lite0,
    load_pretrained_lite0,
    map_state_dict,
    weight_file,
)
from chip_vla.model.errors import ConfigError
from chip_vla.model.processor_chip_vla import NormStats

TINY = dict(vision_backbone="effnet", image_size=64, image_tokens_per_camera=4, hidden_size=32, num_heads=2,
            num_layers=2, ff_mult=2, num_future_tokens=2, lang_tokens=1, dropout=0.0, text_encoder="learned",
            learned_text_dim=8, state_history=(5, 10))


def test_wheel_state_dict_maps_onto_timm_strictly_and_changes_every_tensor() -> None:
    src = torch.load(weight_file(), map_location="cpu", weights_only=True)
    torch.manual_seed(0)
    fresh = _timm_lite0()
    mapped = map_state_dict(src, fresh)
    assert set(mapped) == set(fresh.state_dict())  # every tensor of the wheel has a place, every place a tensor
    loaded = load_pretrained_lite0()
    init = fresh.state_dict()
    same = [k for k, v in loaded.state_dict().items()
            if v.is_floating_point() and torch.equal(v, init[k])]
    assert same == []  # no parameter or BatchNorm statistic keeps its initial value


def test_unmappable_tensor_is_named() -> None:
    with pytest.raises(ConfigError, match="_bogus"):
        map_state_dict({"_bogus.weight": torch.zeros(1)}, _timm_lite0())


def test_token_grid_that_does_not_fit_names_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match="valid: 1, 4, 9, 36"):
        EffNetEncoder(stage=4, grid=4, image_size=96)


def _policy():
    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy

    rng = np.random.default_rng(0)
    lo_s, lo_a = -rng.random(58) - 0.1, -rng.random(35) - 0.1
    stats = NormStats(lo_s, -lo_s, lo_a, -lo_a)
    torch.manual_seed(0)
    return ChipVLAPolicy.create(ChipVLAConfig(**TINY), stats, ["do it"])


def test_checkpoint_holds_no_encoder_weights_and_reloads_identically(tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from chip_vla.model.checkpoint import load_policy, save_pretrained

    p = _policy().eval()
    save_pretrained(p, tmp_path / "ck", dtype=torch.float16)
    keys = list(load_file(str(tmp_path / "ck" / "model.safetensors")))
    assert keys and not any(k.startswith("images.backbone.") for k in keys)
    q = load_policy(tmp_path / "ck")
    for k, v in p.model.images.backbone.state_dict().items():  # the encoder came from the wheel again
        assert torch.equal(v, q.model.images.backbone.state_dict()[k])
    obs = {"images": np.random.default_rng(1).integers(0, 256, (2, 3, 64, 64), dtype=np.uint8),
           "state": np.zeros(58, np.float32), "instruction": "do it",
           "state_history": np.zeros((2, 58), np.float32)}
    noise = torch.zeros(1, 16, 35)
    a, b = p.predict_action_chunk(obs, noise=noise), q.predict_action_chunk(obs, noise=noise)
    assert float((a - b).abs().max()) < 5e-3  # fp16 weights


def test_onnx_graph_includes_the_encoder_and_matches_torch(tmp_path: Path) -> None:
    from chip_vla.model.onnx_policy import OnnxPolicy, export_onnx

    p = _policy()
    report = export_onnx(p, tmp_path / "p.onnx")
    assert report["max_abs_diff"] <= 1e-4
    o = OnnxPolicy.load(tmp_path / "p.onnx")
    assert "state_history" in [i.name for i in o.session.get_inputs()]


def test_release_copy_is_fp16_without_the_encoder_and_loads(tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from chip_vla.model.checkpoint import load_policy, release_checkpoint, save_pretrained

    p = _policy().eval()
    save_pretrained(p, tmp_path / "ck")
    stats = tmp_path / "stats.json"
    stats.write_text("{}")
    out = release_checkpoint(tmp_path / "ck", tmp_path / "rel", dataset_stats=stats)
    state = load_file(str(out / "model.safetensors"))
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float16}
    assert (out / "dataset_stats.json").exists() and (out / "config.json").exists()
    assert load_policy(out).config == p.config
