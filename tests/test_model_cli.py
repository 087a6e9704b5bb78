"""``chip-vla finetune`` / ``export-onnx`` end to end on a recorded synthetic dataset (ChunkDataset).

Also runs the fine-tune under ``accelerate launch`` with one CPU process (the multi-GPU path).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_model_helpers import single_thread, tiny_config  # noqa: F401 (fixture)

from chip_vla import cli
from chip_vla.model.configuration_chip_vla import config_to_dict
from chip_vla.train.run_logs import read_csv

pytest.importorskip("chip_vla.data.training")

TRAIN = {"save_every": 2, "val_every": 2, "log_every": 1, "val_batches": 1, "num_workers": 0}

pytestmark = pytest.mark.usefixtures("single_thread")


def _yaml(tmp_path: Path, **model) -> Path:
    cfg = config_to_dict(tiny_config(**model))
    for k in ("text_feature_dim", "instructions"):
        cfg.pop(k)
    p = tmp_path / "tiny.yaml"
    p.write_text(yaml.safe_dump({"model": cfg, "train": TRAIN}))
    return p


def _finetune_args(root: Path, out: Path, cfg: Path, cache: Path, *extra: str) -> list[str]:
    return ["finetune", "--dataset", str(root), "--out", str(out), "--config", str(cfg), "--batch-size", "8",
            "--device", "cpu", "--cache-dir", str(cache), "--no-progress", *extra]


def test_finetune_resume_and_export_from_the_command_line(synthetic_root, tmp_path, capsys):
    cfg, out, cache = _yaml(tmp_path), tmp_path / "runs" / "tiny", tmp_path / "cache"
    assert cli.main(_finetune_args(synthetic_root, out, cfg, cache, "--steps", "4")) == 0
    for name in ("config.json", "normalization.json", "train_log.csv", "val_log.csv"):
        assert (out / name).is_file(), name
    assert (out / "checkpoints" / "last").resolve().name == "step_000004"
    assert any((out / "tb").iterdir())
    saved = json.loads((out / "config.json").read_text())
    assert saved["model"]["instructions"]  # instruction table comes from the dataset
    assert cli.main(_finetune_args(synthetic_root, out, cfg, cache, "--steps", "6", "--resume")) == 0
    assert [r["step"] for r in read_csv(out / "train_log.csv")] == [1, 2, 3, 4, 5, 6]
    assert (out / "checkpoints" / "last").resolve().name == "step_000006"
    capsys.readouterr()
    assert cli.main(["export-onnx", "--checkpoint", str(out), "--out", str(tmp_path / "p.onnx")]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["max_abs_diff"] <= 1e-4


def test_dataset_not_matching_the_config_is_one_clear_error(synthetic_root, tmp_path, capsys):
    out = tmp_path / "runs" / "onecam"
    cfg = _yaml(tmp_path, cameras=("left",))
    assert cli.main(_finetune_args(synthetic_root, out, cfg, tmp_path / "cache", "--steps", "2")) == 2
    err = capsys.readouterr().err
    assert str(synthetic_root) in err and "'images' has 2 camera(s)" in err and "cameras=['left']" in err
    assert not out.exists()  # nothing written


def test_accelerate_launch_one_cpu_process(synthetic_root, tmp_path):
    cfg, out = _yaml(tmp_path), tmp_path / "runs" / "acc"
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--num_processes", "1", "--num_machines", "1",
           "--cpu", "--mixed_precision", "no", "--dynamo_backend", "no", "-m", "chip_vla.app.cli",
           *_finetune_args(synthetic_root, out, cfg, tmp_path / "cache", "--steps", "2")]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert (out / "checkpoints" / "last" / "model.safetensors").is_file()
    assert (out / "checkpoints" / "last" / "rng_rank0.pt").is_file()


@pytest.mark.slow
def test_two_cpu_processes_shard_the_data_and_resume(synthetic_root, tmp_path):
    """DDP over gloo with torchrun (accelerate picks the ranks up): one RNG file per rank, resume works."""
    cfg, out = _yaml(tmp_path), tmp_path / "runs" / "ddp"
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "-m", "chip_vla.app.cli"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for steps, extra in (("2", ()), ("4", ("--resume",))):
        res = subprocess.run([*torchrun, *_finetune_args(synthetic_root, out, cfg, tmp_path / "cache", "--steps", steps,
                                                         *extra)], capture_output=True, text=True, timeout=600, env=env)
        assert res.returncode == 0, res.stderr[-2000:]
        assert len([ln for ln in res.stdout.splitlines() if ln.startswith("{")]) == 1  # rank 0 prints the summary
    last = out / "checkpoints" / "last"
    assert last.resolve().name == "step_000004"
    assert (last / "rng_rank0.pt").is_file() and (last / "rng_rank1.pt").is_file()
    assert [r["step"] for r in read_csv(out / "train_log.csv")] == [1, 2, 3, 4]
