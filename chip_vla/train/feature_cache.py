"""Frozen-encoder feature cache: every frame's EfficientNet-Lite0 tokens computed once per dataset.

With ``vision_backbone="effnet"`` the encoder is frozen, so its output for a frame never changes:
training reads ``(n_cams, P, C)`` float16 tokens from a memory map instead of running the CNN per
batch. Each frame is stored ``copies`` times: copy 0 clean, copies 1.. augmented (integer random
shift of up to ``shift_px`` with replicated borders, like the CNN's DrQ shift, and a brightness /
contrast jitter of up to ``±jitter``), seeded by (row, copy), so a rebuild gives the same bytes.
Training draws one copy per sample; validation reads copy 0.

Layout: ``<cache_dir>/<hash of the dataset roots>/features.f16`` of shape
``(rows, copies, n_cams, P, C)`` float16 (rows = every frame of every root, the
:class:`~chip_vla.data.training.ChunkDataset` row order) and ``features.json``:

* ``key``: what the features depend on — encoder, weights' SHA-256, truncation stage, token grid,
  policy image size, the dataset's stored size, the image path's resampling version, the
  augmentation (copies, shift, jitter). A cache with another key is **refused**
  (:class:`FeatureCacheError` naming the path and ``--rebuild-cache``), never silently mixed;
* ``dataset``: the frame caches' fingerprints and the row count; a changed dataset is rebuilt;
* ``done_rows`` / ``complete``: progress. The build runs the encoder through onnxruntime (one
  thread) in blocks of rows; after each block the data is flushed and then the JSON is replaced
  atomically, so a killed build resumes at the last recorded block (``done_rows``).

Size: ``rows · copies · n_cams · P · C · 2`` bytes — at 9 tokens × 112 channels, 4 copies, stereo:
16 kB per frame (a 200-episode, 20 s dataset: 1.3 GB).
"""

from __future__ import annotations

import hashlib
import json
import logging
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from chip_vla import constants as C
from chip_vla.data.atomic import write_json_atomic
from chip_vla.data.frame_cache import default_cache_dir
from chip_vla.data.video import RESAMPLING_VERSION
from chip_vla.model.configuration_chip_vla import ChipVLAConfig
from chip_vla.model.errors import ModelError

log = logging.getLogger(__name__)
FORMAT = "chip_vla_features/1"
BLOCK_ROWS = 64  # rows per encoder call and per progress record


class FeatureCacheError(ModelError, ValueError):
    """A feature cache that does not belong to this run's encoder / image size / augmentation."""


@dataclass(frozen=True)
class FeatureCacheConfig:
    """How the cache is built."""

    copies: int = 4  # stored versions of each frame: 1 clean + (copies - 1) augmented
    shift_px: int = 4  # max integer shift of the augmented copies [px]
    jitter: float = 0.15  # max relative brightness / contrast change of the augmented copies
    runtime: str = "onnx"  # "onnx" (onnxruntime, 1 thread) or "torch"

    def __post_init__(self) -> None:
        if self.copies < 1 or self.shift_px < 0 or not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"FeatureCacheConfig: copies >= 1, shift_px >= 0, jitter in [0, 1); got {self}")
        if self.runtime not in ("onnx", "torch"):
            raise ValueError(f"FeatureCacheConfig.runtime={self.runtime!r}; valid: onnx, torch")


def augment(frames: np.ndarray, rows: np.ndarray, copy: int, fc: FeatureCacheConfig) -> np.ndarray:
    """(N, n_cams, 3, H, W) uint8 -> float32 [0, 1], augmented for ``copy`` > 0 (seeded by row and copy)."""
    x = frames.astype(np.float32) / 255.0
    if copy == 0:
        return x
    out = np.empty_like(x)
    p = fc.shift_px
    for i, r in enumerate(rows):
        rng = np.random.default_rng([int(r), int(copy), 0xFEA7])
        for c in range(x.shape[1]):
            img = x[i, c]
            if p > 0:
                dy, dx = rng.integers(0, 2 * p + 1, 2)
                pad = np.pad(img, ((0, 0), (p, p), (p, p)), mode="edge")
                img = pad[:, dy:dy + img.shape[1], dx:dx + img.shape[2]]
            b, k = rng.uniform(-fc.jitter, fc.jitter, 2)
            mean = img.mean()
            out[i, c] = np.clip((img - mean) * (1.0 + k) + mean * (1.0 + b), 0.0, 1.0)
    return out


class _Encoder:
    """The frozen encoder as a (N, 3, H, W) float [0, 1] -> (N, P, C) float32 function (ONNX or torch)."""

    def __init__(self, cfg: ChipVLAConfig, runtime: str) -> None:
        from chip_vla.model.effnet import EffNetEncoder

        grid = int(np.sqrt(cfg.image_tokens_per_camera))
        self.torch = EffNetEncoder(cfg.effnet_stage, grid, cfg.image_size).eval()
        self.session = None
        if runtime == "onnx":
            import onnxruntime as ort

            with tempfile.TemporaryDirectory() as d:
                path = Path(d) / "encoder.onnx"
                x = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", category=DeprecationWarning)  # the legacy exporter
                    torch.onnx.export(self.torch, (x,), str(path), input_names=["x"], output_names=["tokens"],
                                      dynamic_axes={"x": {0: "n"}, "tokens": {0: "n"}}, opset_version=17,
                                      dynamo=False)
                opts = ort.SessionOptions()
                opts.intra_op_num_threads = 1
                opts.inter_op_num_threads = 1
                self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])

    @torch.no_grad()
    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.session is not None:
            return self.session.run(["tokens"], {"x": np.ascontiguousarray(x, np.float32)})[0]
        return self.torch(torch.from_numpy(x)).numpy()


class FeatureCache:
    """Read access to a built cache; pickles without its memory map (safe for DataLoader workers)."""

    def __init__(self, path: Path, shape: tuple[int, ...]) -> None:
        self.path = Path(path)
        self.shape = tuple(shape)
        self._mm: np.memmap | None = None

    @property
    def copies(self) -> int:
        return self.shape[1]

    def array(self) -> np.memmap:
        if self._mm is None:
            self._mm = np.memmap(self.path, dtype=np.float16, mode="r", shape=self.shape)
        return self._mm

    def get(self, row: int, copy: int = 0) -> np.ndarray:
        return np.array(self.array()[row, copy])  # (n_cams, P, C) float16

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "shape": self.shape, "_mm": None}


def cache_key(ds: Any, cfg: ChipVLAConfig, fc: FeatureCacheConfig) -> dict[str, Any]:
    from chip_vla.model.effnet import encoder_key

    key = encoder_key(cfg.effnet_stage, int(np.sqrt(cfg.image_tokens_per_camera)), cfg.image_size)
    return {**key, "stored_size": list(ds.stored_size or ()), "image_path": RESAMPLING_VERSION,
            "copies": fc.copies, "shift_px": fc.shift_px, "jitter": fc.jitter}


def build_or_open(ds: Any, cfg: ChipVLAConfig, fc: FeatureCacheConfig | None = None,
                  cache_dir: Path | None = None, rebuild: bool = False, progress: bool = True) -> FeatureCache:
    """The feature cache of ``ds`` (a :class:`~chip_vla.data.training.ChunkDataset`), computing what is missing."""
    fc = fc or FeatureCacheConfig()
    roots = sorted({str(e.root) for e in ds.episodes})
    folder = (Path(cache_dir) if cache_dir else default_cache_dir()) / (
        "features-" + hashlib.sha1("|".join(roots).encode()).hexdigest()[:16])
    folder.mkdir(parents=True, exist_ok=True)
    data_path, meta_path = folder / "features.f16", folder / "features.json"
    key = cache_key(ds, cfg, fc)
    grid = int(np.sqrt(cfg.image_tokens_per_camera))
    from chip_vla.model.effnet import STAGE_CHANNELS

    shape = (ds.num_rows, fc.copies, len(cfg.cameras), grid * grid, STAGE_CHANNELS[cfg.effnet_stage])
    dataset = {"roots": roots, "frames": [c.path.name + ":" + str(c.shape) for c in ds.caches],
               "frame_meta": [_read(c.path.with_suffix(".json")).get("fingerprint") for c in ds.caches],
               "rows": ds.num_rows}
    have = _read(meta_path)
    if have and have.get("key") != key and not rebuild:
        diff = sorted(k for k in key if have.get("key", {}).get(k) != key[k])
        raise FeatureCacheError(f"{meta_path}: the feature cache was computed with other {', '.join(diff)} "
                                f"({', '.join(f'{k}={have.get('key', {}).get(k)!r}' for k in diff)}); pass "
                                f"--rebuild-cache to recompute it (or --cache-dir elsewhere)")
    fresh = rebuild or not have or have.get("dataset") != dataset or have.get("format") != FORMAT \
        or not data_path.exists() or data_path.stat().st_size != int(np.prod(shape)) * 2
    if fresh:
        meta_path.unlink(missing_ok=True)
        data_path.unlink(missing_ok=True)
        np.memmap(data_path, dtype=np.float16, mode="w+", shape=shape).flush()
        have = {"format": FORMAT, "key": key, "dataset": dataset, "shape": list(shape), "done_rows": 0,
                "complete": False}
        write_json_atomic(meta_path, have)
    if have.get("complete"):
        return FeatureCache(data_path, shape)
    _fill(ds, cfg, fc, data_path, meta_path, have, shape, progress)
    return FeatureCache(data_path, shape)


def _fill(ds: Any, cfg: ChipVLAConfig, fc: FeatureCacheConfig, data_path: Path, meta_path: Path,
          meta: dict[str, Any], shape: tuple[int, ...], progress: bool) -> None:
    from tqdm import tqdm

    enc = _Encoder(cfg, fc.runtime)
    out = np.memmap(data_path, dtype=np.float16, mode="r+", shape=shape)
    n, start = shape[0], int(meta.get("done_rows", 0))
    n_cams, S = len(cfg.cameras), cfg.image_size
    bar = tqdm(total=n, initial=start, desc=f"feature cache {data_path.parent.name}", unit="frame",
               disable=not progress, dynamic_ncols=True)
    try:
        for r0 in range(start, n, BLOCK_ROWS):
            rows = np.arange(r0, min(r0 + BLOCK_ROWS, n))
            frames = np.stack([ds.images_at(int(g)) for g in rows])  # (N, n_cams, 3, S, S) uint8
            for k in range(fc.copies):
                x = augment(frames, rows, k, fc).reshape(-1, 3, S, S)
                out[rows, k] = enc(x).reshape(len(rows), n_cams, *shape[3:]).astype(np.float16)
            out.flush()
            meta["done_rows"] = int(rows[-1] + 1)
            write_json_atomic(meta_path, meta)  # after the flush: a kill resumes at a recorded block
            bar.update(len(rows))
    finally:
        bar.close()
        del out
    meta["complete"] = True
    write_json_atomic(meta_path, meta)


def _read(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


class FeatureView(torch.utils.data.Dataset):
    """A ChunkDataset whose samples carry cached encoder tokens (``BATCH_IMAGE_FEATURES``) instead of images."""

    def __init__(self, base: Any, cache: FeatureCache, augment_copies: bool) -> None:
        self.base = base
        self.cache = cache
        self.augment_copies = augment_copies and cache.copies > 1
        base.with_images = False

    def __len__(self) -> int:
        return len(self.base)

    def __getattr__(self, name: str) -> Any:  # stats, instructions, episodes, ... of the base view
        if name in ("base", "cache", "augment_copies"):
            raise AttributeError(name)
        return getattr(self.base, name)

    def __getitem__(self, key: int) -> dict[str, Any]:
        """``key`` = sample index, or ``index + len * epoch`` from a ``tag_epochs`` sampler: the augmented
        copy is then a function of (sample, epoch), so a resumed run reads the same copies."""
        epoch, i = divmod(int(key), len(self.base)) if key >= 0 else (0, int(key))
        item = self.base[i]
        copy = 0
        if self.augment_copies:
            copy = int(np.random.default_rng([i, epoch, 0xC0B1]).integers(self.cache.copies))
        item[C.BATCH_IMAGE_FEATURES] = torch.from_numpy(self.cache.get(self.base.row(i), copy))
        return item


__all__ = ["FeatureCache", "FeatureCacheConfig", "FeatureCacheError", "FeatureView", "augment", "build_or_open"]
