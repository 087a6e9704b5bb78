"""Config validation: each bad value is one clear error naming the field (and the file)."""

from __future__ import annotations

import pytest
from test_model_helpers import tiny_config

from chip_vla.model.configuration_chip_vla import (
    ChipVLAConfig,
    TrainConfig,
    cpu_preset,
    gpu_preset,
    load_config_file,
)
from chip_vla.model.errors import ConfigError


@pytest.mark.parametrize("kw, field", [
    (dict(hidden_size=250, num_heads=4), "hidden_size"),
    (dict(image_tokens_per_camera=16), "image_tokens_per_camera"),  # 6x6 CNN map at 96 px
    (dict(image_tokens_per_camera=10), "image_tokens_per_camera"),
    (dict(action_dim=34), "action_dim"),
    (dict(state_dim=57), "state_dim"),
    (dict(n_action_steps=17), "n_action_steps"),
    (dict(vision_backbone="resnet"), "vision_backbone"),
    (dict(vision_backbone="pretrained"), "vision_model_path"),
    (dict(text_encoder="clip"), "text_encoder"),
    (dict(num_layers=0), "num_layers"),
    (dict(dropout=1.0), "dropout"),
    (dict(cameras=()), "cameras"),
])
def test_bad_model_config_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        ChipVLAConfig(**kw)


@pytest.mark.parametrize("kw, field", [
    (dict(lr=0.0), "lr"),
    (dict(steps=0), "steps"),
    (dict(save_every=15, log_every=10), "save_every"),
    (dict(warmup_ratio=1.0), "warmup_ratio"),
    (dict(device="tpu"), "device"),
    (dict(val_fraction=0.0), "val_fraction"),
])
def test_bad_train_config_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        TrainConfig(**kw)


def test_presets_are_valid_and_the_gpu_one_is_larger():
    (cm, ct), (gm, gt) = cpu_preset(), gpu_preset()
    assert cm.hidden_size == 256 and cm.num_layers == 4 and cm.image_size == 96
    assert gm.hidden_size > cm.hidden_size and gm.num_layers > cm.num_layers
    assert gm.num_future_tokens > cm.num_future_tokens and gt.batch_size > ct.batch_size
    assert (ct.lr, ct.weight_decay, ct.betas, ct.warmup_ratio) == (1e-4, 1e-5, (0.95, 0.999), 0.05)
    assert tiny_config().cnn_feature_side == 4


def test_yaml_file_overrides_and_errors_name_file_and_field(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("preset: gpu\nmodel: {num_layers: 6}\ntrain: {batch_size: 7}\n")
    m, t = load_config_file(good)
    assert (m.num_layers, m.hidden_size, t.batch_size) == (6, 512, 7)

    bad = tmp_path / "bad.yaml"
    bad.write_text("model: {hidden_size: 100, num_heads: 8}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*hidden_size=100"):
        load_config_file(bad)

    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("model: {hiden_size: 128}\n")
    with pytest.raises(ConfigError, match=r"unknown\.yaml.*hiden_size.*valid ChipVLAConfig fields are:.*hidden_size"):
        load_config_file(unknown)

    top = tmp_path / "top.yaml"
    top.write_text("modle: {}\n")
    with pytest.raises(ConfigError, match=r"top\.yaml.*modle.*preset, model, train"):
        load_config_file(top)

    broken = tmp_path / "broken.yaml"
    broken.write_text("model: [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml.*not valid YAML"):
        load_config_file(broken)
