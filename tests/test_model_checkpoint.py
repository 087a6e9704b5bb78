"""Save/load round trip and bad input: damaged checkpoints, mismatched data, existing runs.

Each bad input must give one clear error naming the file (or dataset) and the field, and leave
what is on disk untouched.
"""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from test_model_helpers import (  # noqa: F401 (fixture)
    KnownFunctionDataset,
    known_data,
    observation,
    single_thread,
    tiny_config,
    tiny_train,
)

from chip_vla.constants import BATCH_ACTION
from chip_vla.model.checkpoint import load_policy, save_pretrained
from chip_vla.model.configuration_chip_vla import RunConfig
from chip_vla.model.errors import CheckpointError, ConfigError, DatasetMismatchError, OutputExistsError
from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
from chip_vla.train.data_bridge import TrainingData, check_features
from chip_vla.train.training import finetune

pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    data = known_data(n_train=16, n_val=8)
    torch.manual_seed(0)
    policy = ChipVLAPolicy.create(tiny_config(), data.stats, data.instructions)
    with torch.no_grad():  # move weights off their init so a reload that silently re-inits would show
        for p in policy.parameters():
            p.add_(0.01 * torch.randn_like(p))
    path = save_pretrained(policy, tmp_path_factory.mktemp("ckpt") / "policy")
    return policy, path


def _snapshot(path):
    return {p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_round_trip_gives_identical_chunks(saved):
    policy, path = saved
    loaded = load_policy(path)
    obs = observation(policy.config, batch=3)
    noise = torch.randn(3, 16, 35, generator=torch.Generator().manual_seed(1))
    assert torch.equal(policy.predict_action_chunk(obs, noise=noise), loaded.predict_action_chunk(obs, noise=noise))
    assert loaded.config == policy.config
    assert (loaded.stats.action_high == policy.stats.action_high).all()


def _damaged(saved, tmp_path, name, damage):
    _, path = saved
    ck = tmp_path / "ck"
    shutil.copytree(path, ck)
    damage(ck / name)
    before = _snapshot(ck)
    return ck, before


def test_truncated_weights_name_the_file(saved, tmp_path):
    def truncate(p):
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])

    ck, before = _damaged(saved, tmp_path, "model.safetensors", truncate)
    with pytest.raises(CheckpointError, match=r"model\.safetensors.*corrupt or truncated"):
        load_policy(ck)
    assert _snapshot(ck) == before


def test_corrupt_config_names_the_file(saved, tmp_path):
    ck, before = _damaged(saved, tmp_path, "config.json", lambda p: p.write_text(p.read_text()[:40]))
    with pytest.raises(CheckpointError, match=r"config\.json.*corrupt or truncated"):
        load_policy(ck)
    assert _snapshot(ck) == before


def _edit_config(p, **model):
    d = json.loads(p.read_text())
    d["model"].update(model)
    p.write_text(json.dumps(d))


def test_config_sizes_that_do_not_fit_the_weights(saved, tmp_path):
    ck, _ = _damaged(saved, tmp_path, "config.json", lambda p: _edit_config(p, hidden_size=48))
    with pytest.raises(CheckpointError, match=r"model\.safetensors.*tensor '.*' has shape .*config\.json"):
        load_policy(ck)


def test_invalid_config_value_names_file_and_field(saved, tmp_path):
    ck, _ = _damaged(saved, tmp_path, "config.json", lambda p: _edit_config(p, num_heads=3))
    with pytest.raises(ConfigError, match=r"config\.json.*hidden_size=32 must be divisible by num_heads=3"):
        load_policy(ck)
    ck2, _ = _damaged(saved, tmp_path / "2", "config.json", lambda p: _edit_config(p, dit_width=3))
    with pytest.raises(ConfigError, match=r"config\.json.*unknown field\(s\) dit_width"):
        load_policy(ck2)


def test_missing_normalisation_names_the_file(saved, tmp_path):
    ck, _ = _damaged(saved, tmp_path, "normalization.json", lambda p: p.unlink())
    with pytest.raises(CheckpointError, match=r"normalization\.json"):
        load_policy(ck)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_policy(tmp_path / "nowhere")


def test_dataset_with_a_missing_camera_or_wrong_action_size(tmp_path):
    one_cam = KnownFunctionDataset(4, n_cameras=1)
    data = TrainingData(train=one_cam, val=None, stats=known_data(8, 4).stats, instructions=one_cam.instructions,
                        source="data/one_cam")
    out = tmp_path / "run"
    with pytest.raises(DatasetMismatchError, match=r"data/one_cam.*'images' has 1 camera.*cameras=\['left', 'right'\]"):
        check_features(data, tiny_config())

    class Short(KnownFunctionDataset):
        def __getitem__(self, i):
            x = super().__getitem__(i)
            x[BATCH_ACTION] = x[BATCH_ACTION][:, :34]
            return x

    short = TrainingData(train=Short(4), val=None, stats=data.stats, instructions=one_cam.instructions,
                         source="data/short")
    with pytest.raises(DatasetMismatchError, match=r"data/short.*'action' has shape \(16, 34\).*action_dim=35"):
        check_features(short, tiny_config())
    assert not out.exists()


def test_existing_run_is_not_overwritten_and_bad_resume_state(tmp_path):
    data = known_data(n_train=16, n_val=8)
    out = tmp_path / "run"
    run = RunConfig(model=tiny_config(), train=tiny_train(steps=4, save_every=2, log_every=2, val_every=2))
    finetune(out, data, run, progress=False)
    before = _snapshot(out)
    with pytest.raises(OutputExistsError, match=r"run already holds a run.*--resume"):
        finetune(out, data, run, progress=False)
    assert _snapshot(out) == before

    other = RunConfig(model=tiny_config(hidden_size=64), train=run.train)
    with pytest.raises(ConfigError, match=r"config\.json: model\.hidden_size=32 in the run, 64 requested"):
        finetune(out, data, other, resume=True, progress=False)
    assert _snapshot(out) == before

    state = out / "checkpoints" / "last" / "training_state.pt"
    state.write_bytes(state.read_bytes()[:100])
    more = RunConfig(model=run.model, train=tiny_train(steps=6, save_every=2, log_every=2, val_every=2))
    with pytest.raises(CheckpointError, match=r"training_state\.pt.*corrupt or truncated"):
        finetune(out, data, more, resume=True, progress=False)
