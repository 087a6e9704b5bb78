"""Test-wide settings: offline Hugging Face, project-local caches, shared generated datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_REPO = Path(__file__).resolve().parent.parent
# Must be set before huggingface_hub / datasets / lerobot are imported (they read them at import).
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_HOME", str(_REPO / ".hf_home"))
os.environ.setdefault("CHIP_VLA_CACHE", str(_REPO / ".cache" / "chip_vla_tests"))
os.environ.setdefault("SVT_LOG", "1")
# One BLAS/OpenMP thread per process (the house rule), and the same rounding wherever the suite runs: the
# closed-loop sims (two-robot lift, contact-rich tasks) are chaotic, and a 2-thread OpenBLAS reduction order
# changes their outcome (measured: collab seed 1007 lifts with 1 thread, is pushed away with 2).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
# (set before numpy loads: no pytest plugin of this project imports it earlier, checked with threadpoolctl)


# ----------------------------------------------------------------------------- data layer
@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small chip_vla dataset from the synthetic source (6 episodes, varying lengths, 32 px)."""
    from chip_vla.data.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("data") / "synthetic", n_episodes=6,
                                  frames_per_episode=24, image_size=32, seed=3, length_jitter=0.4,
                                  success_prob=0.7)


# ----------------------------------------------------------------------------- pipeline (rollout tests)
TINY_MODEL = dict(image_size=32, cnn_channels=[8, 16, 32], image_tokens_per_camera=4, hidden_size=32, num_heads=2,
                  num_layers=2, ff_mult=2, num_future_tokens=2, lang_tokens=1, vl_self_attention_layers=1,
                  dropout=0.0, random_shift_px=0, text_encoder="learned", learned_text_dim=8)


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """collect (2 short box_lift episodes) -> finetune (4 steps) through the CLI, as a user would."""
    import yaml

    from chip_vla import cli

    root = tmp_path_factory.mktemp("pipeline")
    ds, run = root / "ds", root / "run"
    cfg = root / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({"model": TINY_MODEL, "train": {"save_every": 2, "val_every": 2, "log_every": 1,
                                                                  "val_batches": 1, "num_workers": 0}}))
    assert cli.main(["collect", "--task", "box_lift", "--episodes", "2", "--out", str(ds), "--time-limit", "1.0",
                     "--keep-failures", "--image-size", "32", "32", "--no-progress"]) == 0
    assert cli.main(["finetune", "--dataset", str(ds), "--out", str(run), "--config", str(cfg), "--steps", "4",
                     "--batch-size", "8", "--device", "cpu", "--cache-dir", str(root / "cache"), "--threads", "1",
                     "--no-progress"]) == 0
    return {"root": root, "ds": ds, "run": run}
