"""The model's view of training data: splits, statistics, instructions, and a feature check.

``chip_vla.data.training.ChunkDataset`` provides the samples (dicts of BATCH_* keys); this
module opens it (with the config's ``state_history``), checks that its features match the config
before a run writes anything, and with ``vision_backbone="effnet"`` + ``train.feature_cache`` wraps
both splits in the frozen encoder's feature cache (:mod:`chip_vla.train.feature_cache`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset

from chip_vla import constants as C
from chip_vla.model.configuration_chip_vla import ChipVLAConfig, TrainConfig
from chip_vla.model.errors import DatasetMismatchError
from chip_vla.model.processor_chip_vla import NormStats, relative_selection


@dataclass
class TrainingData:
    """Train / validation splits with the statistics of the training split."""

    train: Dataset
    val: Dataset | None
    stats: NormStats
    instructions: list[str]
    source: str  # names the dataset(s) in error messages
    stored_image_size: int | None = None  # the datasets' stored image side [px] (the image path's middle size)
    roots: tuple[Path, ...] = ()  # the dataset folders (their fingerprints go into the run's provenance)


def load_training_data(roots: list[Path], model_cfg: ChipVLAConfig, train_cfg: TrainConfig,
                       cache_dir: Path | None = None, rebuild_cache: bool = False,
                       progress: bool = True) -> TrainingData:
    """Open ``roots`` as chip_vla datasets (episodes held out by ``val_fraction``) and check them."""
    from chip_vla.data.training import ChunkDataset

    source = ", ".join(str(r) for r in roots)
    kw = dict(chunk=model_cfg.chunk_size, image_size=model_cfg.image_size, val_fraction=train_cfg.val_fraction,
              seed=train_cfg.seed, cache_dir=cache_dir, state_history=model_cfg.state_history,
              drop_pauses=train_cfg.drop_pauses)
    train = ChunkDataset([Path(r) for r in roots], split="train", **kw)
    val = ChunkDataset([Path(r) for r in roots], split="val", **kw)
    if len(val) == 0:
        val = None
    stats = NormStats.from_dataset_stats(train.stats, f"{source} (statistics)")
    if model_cfg.relative_positions:
        stats = relative_action_ranges(train, stats, model_cfg.relative_positions)
    instructions = list(dict.fromkeys(list(train.instructions) + (list(val.instructions) if val else [])))
    stored = train.stored_size[0] if train.stored_size and train.stored_size[0] == train.stored_size[1] else None
    data = TrainingData(train=train, val=val, stats=stats, instructions=instructions, source=source,
                        stored_image_size=stored, roots=tuple(Path(r) for r in roots))
    check_features(data, model_cfg)
    if model_cfg.vision_backbone == "effnet" and train_cfg.feature_cache:
        from chip_vla.train.feature_cache import FeatureCacheConfig, FeatureView, build_or_open

        cache = build_or_open(train, model_cfg, FeatureCacheConfig(copies=train_cfg.feature_copies),
                              cache_dir=cache_dir, rebuild=rebuild_cache, progress=progress)
        data.train = FeatureView(train, cache, augment_copies=True)
        data.val = FeatureView(val, cache, augment_copies=False) if val is not None else None
    return data


def relative_action_ranges(data: Any, stats: NormStats, points: tuple[str, ...]) -> NormStats:
    """``stats`` with the action ranges of ``points``' positions replaced by those of target − measured.

    ``data`` is a :class:`~chip_vla.data.training.ChunkDataset`; the ranges are its 1st / 99th
    percentiles over every frame and chunk step (the dataset statistics' quantile convention), so the
    normalised relative targets span [-1, 1] like the absolute ones.
    """
    import numpy as np

    s_cols, a_cols = np.nonzero(relative_selection(points).numpy())  # the processor's own state -> action pairs
    lo, hi = np.quantile(data.chunk_deltas(a_cols, s_cols), [0.01, 0.99], axis=0)
    action_low, action_high = stats.action_low.copy(), stats.action_high.copy()
    action_low[a_cols], action_high[a_cols] = lo, hi
    return NormStats(stats.state_low, stats.state_high, action_low, action_high).validate("relative action ranges")


def check_features(data: TrainingData, cfg: ChipVLAConfig) -> None:
    """Raise :class:`DatasetMismatchError` naming the dataset and field when a sample does not fit ``cfg``."""
    if len(data.train) == 0:
        raise DatasetMismatchError(f"{data.source}: the training split has no samples")
    sample: dict[str, Any] = data.train[0]
    src = data.source
    for key in (C.BATCH_IMAGES, C.BATCH_STATE, C.BATCH_ACTION, C.BATCH_INSTRUCTION):
        if key not in sample:
            raise DatasetMismatchError(f"{src}: samples have no field {key!r} (fields: {', '.join(sample)})")
    img = torch.as_tensor(sample[C.BATCH_IMAGES])
    want = (cfg.n_cameras, 3, cfg.image_size, cfg.image_size)
    if img.dim() != 4 or img.shape[0] != cfg.n_cameras:
        raise DatasetMismatchError(f"{src}: field {C.BATCH_IMAGES!r} has {img.shape[0] if img.dim() else 0} "
                                   f"camera(s) (shape {tuple(img.shape)}); config cameras={list(cfg.cameras)}")
    if tuple(img.shape) != want:
        raise DatasetMismatchError(f"{src}: field {C.BATCH_IMAGES!r} has shape {tuple(img.shape)}; config expects "
                                   f"{want} (cameras, image_size={cfg.image_size})")
    if img.dtype != torch.uint8:
        raise DatasetMismatchError(f"{src}: field {C.BATCH_IMAGES!r} has dtype {img.dtype}, expected uint8")
    state = torch.as_tensor(sample[C.BATCH_STATE])
    if tuple(state.shape) != (cfg.state_dim,):
        raise DatasetMismatchError(f"{src}: field {C.BATCH_STATE!r} has shape {tuple(state.shape)}; config "
                                   f"state_dim={cfg.state_dim}")
    action = torch.as_tensor(sample[C.BATCH_ACTION])
    if tuple(action.shape) != (cfg.chunk_size, cfg.action_dim):
        raise DatasetMismatchError(f"{src}: field {C.BATCH_ACTION!r} has shape {tuple(action.shape)}; config "
                                   f"expects (chunk_size={cfg.chunk_size}, action_dim={cfg.action_dim})")
    if C.BATCH_ACTION_PAD in sample and tuple(torch.as_tensor(sample[C.BATCH_ACTION_PAD]).shape) != (cfg.chunk_size,):
        raise DatasetMismatchError(f"{src}: field {C.BATCH_ACTION_PAD!r} has shape "
                                   f"{tuple(torch.as_tensor(sample[C.BATCH_ACTION_PAD]).shape)}; expected "
                                   f"(chunk_size={cfg.chunk_size},)")
    if C.BATCH_EMBODIMENT in sample and not 0 <= int(sample[C.BATCH_EMBODIMENT]) < cfg.num_embodiments:
        raise DatasetMismatchError(f"{src}: field {C.BATCH_EMBODIMENT!r}={int(sample[C.BATCH_EMBODIMENT])} is outside "
                                   f"[0, num_embodiments={cfg.num_embodiments})")
    if not data.instructions:
        raise DatasetMismatchError(f"{src}: the dataset lists no instructions ({C.BATCH_INSTRUCTION!r})")
