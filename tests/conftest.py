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


# ----------------------------------------------------------------------------- data layer
@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small chip_vla dataset from the synthetic source (6 episodes, varying lengths, 32 px)."""
    from chip_vla.data.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("data") / "synthetic", n_episodes=6,
                                  frames_per_episode=24, image_size=32, seed=3, length_jitter=0.4,
                                  success_prob=0.7)
