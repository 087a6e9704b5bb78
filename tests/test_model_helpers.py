"""Shared helpers of the chip_vla.model tests (tiny configs, generated data). No tests here."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from chip_vla import layout
from chip_vla.constants import (
    BATCH_ACTION,
    BATCH_ACTION_PAD,
    BATCH_EMBODIMENT,
    BATCH_IMAGES,
    BATCH_INSTRUCTION,
    BATCH_STATE,
    BATCH_TASK_INDEX,
)
from chip_vla.model.configuration_chip_vla import ChipVLAConfig, TrainConfig
from chip_vla.model.processor_chip_vla import NormStats
from chip_vla.train.data_bridge import TrainingData

INSTRUCTIONS = ("follow the square with the right hand", "follow the square with the left hand")


def tiny_config(**kw) -> ChipVLAConfig:
    """A model small enough to train in seconds on 2 cores (32 px, width 32, 2 DiT blocks)."""
    base = dict(image_size=32, cnn_channels=(8, 16, 32), image_tokens_per_camera=4, hidden_size=32, num_heads=2,
                num_layers=2, ff_mult=2, num_future_tokens=2, lang_tokens=1, vl_self_attention_layers=1,
                dropout=0.0, random_shift_px=0, text_encoder="learned", learned_text_dim=8)
    base.update(kw)
    return ChipVLAConfig(**base)


def tiny_train(**kw) -> TrainConfig:
    base = dict(steps=20, batch_size=16, save_every=10, val_every=10, log_every=5, val_batches=2, num_workers=0,
                device="cpu", warmup_ratio=0.05)
    base.update(kw)
    return TrainConfig(**base)


def unit_stats() -> NormStats:
    return NormStats(np.full(layout.STATE_DIM, -1.0), np.full(layout.STATE_DIM, 1.0),
                     np.full(layout.ACTION_DIM, -1.0), np.full(layout.ACTION_DIM, 1.0))


def _rot6d_z(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.zeros_like(yaw)
    return np.stack([c, -s, z, s, c, z], axis=-1)  # first two rows of Rz(yaw)


def known_chunk(u: float, v: float, state: np.ndarray, task: int, chunk: int) -> np.ndarray:
    """The action chunk (chunk, 35) as a known function of the square position (u, v), state and task."""
    frac = np.arange(chunk) / max(chunk - 1, 1)
    a = np.zeros((chunk, layout.ACTION_DIM))
    a[:, layout.ACTION["head.pos"]] = [0.0, 0.0, 0.45]
    a[:, layout.ACTION["head.rot6d"]] = _rot6d_z(np.zeros(chunk))
    active, idle = ("right_wrist", "left_wrist") if task == 0 else ("left_wrist", "right_wrist")
    a[:, layout.ACTION[f"{active}.pos"]] = np.stack([0.3 + 0.1 * frac, 0.4 * (0.5 - u) + 0.1 * frac * state[0],
                                                     0.1 + 0.4 * (0.5 - v) * frac], -1)
    a[:, layout.ACTION[f"{active}.rot6d"]] = _rot6d_z((u - 0.5) * frac)
    a[:, layout.ACTION[f"{idle}.pos"]] = [0.25, 0.0, 0.05]
    a[:, layout.ACTION[f"{idle}.rot6d"]] = _rot6d_z(np.zeros(chunk))
    hand = "right" if task == 0 else "left"
    a[:, layout.ACTION[f"{hand}.compliance"]] = 0.05 * v
    a[:, layout.ACTION[f"{hand}.hand"]] = (frac > u).astype(float)[:, None]
    a[:, layout.ACTION["base.vx"]] = 0.5 * state[1]
    a[:, layout.ACTION["base.height"]] = 0.75
    return a


class KnownFunctionDataset(Dataset):
    """In-memory samples with the BATCH_* keys of chip_vla.data.training.ChunkDataset.

    Each sample shows a coloured square at (u, v) (red: task 0, blue: task 1) in both cameras; the
    chunk is :func:`known_chunk`. ``shuffle_labels`` permutes the chunks across samples (same marginal
    distribution, no relation to the inputs). The last ``pad_last`` steps of odd samples are padding.
    """

    def __init__(self, n: int, image_size: int = 32, chunk: int = 16, seed: int = 0, shuffle_labels: bool = False,
                 pad_last: int = 0, n_cameras: int = 2) -> None:
        rng = np.random.default_rng(seed)
        self.uv = rng.uniform(0.15, 0.85, (n, 2))
        self.task = rng.integers(0, 2, n)
        self.state = rng.uniform(-1, 1, (n, layout.STATE_DIM)).astype(np.float32)
        self.action = np.stack([known_chunk(u, v, s, t, chunk) for (u, v), s, t in
                                zip(self.uv, self.state, self.task, strict=True)]).astype(np.float32)
        if shuffle_labels:
            self.action = self.action[rng.permutation(n)]
        self.pad = np.zeros((n, chunk), dtype=bool)
        if pad_last:
            self.pad[1::2, chunk - pad_last:] = True
        S = image_size
        yy, xx = np.mgrid[0:S, 0:S] / S
        self.images = np.full((n, n_cameras, 3, S, S), 40, dtype=np.uint8)
        for i, ((u, v), t) in enumerate(zip(self.uv, self.task, strict=True)):
            for c in range(n_cameras):
                m = (np.abs(xx - (u - 0.05 * c)) < 0.1) & (np.abs(yy - v) < 0.1)
                self.images[i, c, 0 if t == 0 else 2][m] = 230
        self.instructions = list(INSTRUCTIONS)

    def __len__(self) -> int:
        return len(self.state)

    def __getitem__(self, i: int) -> dict:
        return {BATCH_IMAGES: torch.from_numpy(self.images[i]), BATCH_STATE: torch.from_numpy(self.state[i]),
                BATCH_ACTION: torch.from_numpy(self.action[i]), BATCH_ACTION_PAD: torch.from_numpy(self.pad[i]),
                BATCH_INSTRUCTION: INSTRUCTIONS[int(self.task[i])], BATCH_TASK_INDEX: int(self.task[i]),
                BATCH_EMBODIMENT: 0}


def stats_of(ds: KnownFunctionDataset) -> NormStats:
    """Min/max ranges of a dataset; rot6d fixed to [-1, 1] and compliance to [0, 0.05] as chip_vla.data does."""
    a = ds.action.reshape(-1, layout.ACTION_DIM).astype(np.float64)
    lo, hi = a.min(0), a.max(0)
    for f in layout.ACTION_FIELDS:
        if f.name.endswith(".rot6d"):
            lo[f.slice], hi[f.slice] = -1.0, 1.0
    lo[layout.ACTION_COMPLIANCE], hi[layout.ACTION_COMPLIANCE] = 0.0, layout.COMPLIANCE_MAX
    return NormStats(ds.state.min(0).astype(np.float64), ds.state.max(0).astype(np.float64), lo, hi)


def known_data(n_train: int = 256, n_val: int = 64, shuffle_labels: bool = False, **kw) -> TrainingData:
    train = KnownFunctionDataset(n_train, seed=1, shuffle_labels=shuffle_labels, **kw)
    val = KnownFunctionDataset(n_val, seed=2, **kw)
    return TrainingData(train=train, val=val, stats=stats_of(train), instructions=list(INSTRUCTIONS),
                        source="<known-function data>")


def observation(cfg: ChipVLAConfig, batch: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {BATCH_IMAGES: torch.randint(0, 256, (batch, cfg.n_cameras, 3, cfg.image_size, cfg.image_size),
                                        generator=g, dtype=torch.uint8),
            BATCH_STATE: torch.rand(batch, layout.STATE_DIM, generator=g) * 2 - 1,
            BATCH_INSTRUCTION: [INSTRUCTIONS[i % 2] for i in range(batch)]}


@pytest.fixture
def single_thread():
    """Run a test with one torch thread: on a shared 2-core machine two OpenMP threads per process
    oversubscribe the cores and a small training step gets ~10x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
