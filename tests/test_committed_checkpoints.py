"""The policies committed under checkpoints/<task>/: small fp16 copies that `chip-vla eval --checkpoint` takes as they are.

Each one loads offline (the frozen encoder from its wheel), matches its task's cameras and instruction,
and predicts a finite action chunk; its recorded evaluation used seeds >= 1000 only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
COMMITTED = sorted(p for p in (REPO / "checkpoints").glob("*") if (p / "model.safetensors").exists())


def test_there_is_a_committed_checkpoint():
    assert COMMITTED, "no checkpoints/<task>/model.safetensors in the repository"


@pytest.mark.parametrize("ckpt", COMMITTED, ids=[p.name for p in COMMITTED])
def test_committed_checkpoint_loads_and_acts(ckpt: Path):
    from safetensors.torch import load_file

    from chip_vla import layout
    from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE, CAMERA_NAMES
    from chip_vla.model.checkpoint import load_policy
    from chip_vla.tasks import load_task

    size = sum(f.stat().st_size for f in ckpt.iterdir() if f.is_file() and not f.name.startswith("policy.onnx"))
    assert size <= 15 * 2**20, f"{ckpt}: {size / 2**20:.1f} MB > 15 MB"
    weights = load_file(str(ckpt / "model.safetensors"))
    assert {v.dtype for v in weights.values() if v.is_floating_point()} == {torch.float16}
    task = load_task(ckpt.name)
    policy = load_policy(ckpt)
    cfg = policy.config
    assert tuple(cfg.cameras) == tuple(CAMERA_NAMES)  # the head stereo pair the tasks render
    assert task.instruction in cfg.instructions
    n_cam, s = len(cfg.cameras), cfg.image_size
    obs = {BATCH_IMAGES: torch.full((1, n_cam, 3, s, s), 128, dtype=torch.uint8),
           BATCH_STATE: torch.zeros(1, layout.STATE_DIM), BATCH_INSTRUCTION: [task.instruction]}
    chunk = policy.predict_action_chunk(obs, noise=torch.zeros(1, cfg.chunk_size, cfg.action_dim))
    assert chunk.shape == (1, cfg.chunk_size, layout.ACTION_DIM)
    assert np.isfinite(chunk.numpy()).all()
    evals = sorted(ckpt.glob("eval_seed*.json"))
    assert evals, f"{ckpt}: no recorded evaluation (eval_seed<S>.json)"
    for e in evals:
        info = json.loads(e.read_text())
        assert info["task"] == ckpt.name
        assert min(ep["seed"] for ep in info["per_episode"]) >= 1000  # never a demonstration seed
        assert info["aggregated"]["n_episodes"] >= 20
