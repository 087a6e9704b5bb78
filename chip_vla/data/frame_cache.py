"""Decoded-frame cache: every frame of a dataset decoded once into a uint8 memory map on disk.

Layout: one file per (dataset, resolution), ``(N, n_cams, 3, H, W)`` uint8 (channel-first,
the order the model takes), rows in the dataset's episode order. Training then reads a
sample with one memory-mapped copy and never decodes video per batch.

Size: ``N · n_cams · 3 · H · W`` bytes — 55,296 B per stereo frame at 96 px (98,304 B at
128 px). A 400-episode dataset at 20 fps needs, at 96 px, 13.3 GB if episodes average 30 s,
26.5 GB at 60 s, 53.1 GB at the 120 s limit (:func:`cache_bytes`).

The cache lives under ``cache_dir`` (default ``$CHIP_VLA_CACHE`` or ``~/.cache/chip_vla``) in a
folder named by a hash of the dataset path; a JSON file beside the data records a
fingerprint of the dataset (episode lengths, video file sizes and mtimes), and a stale or
half-written cache is rebuilt. The data file is written under a temporary name and renamed,
so an interrupted build leaves no cache that looks valid.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla.data.atomic import write_json_atomic
from chip_vla.data.reader import DatasetReader

CACHE_FORMAT = "chip_vla_frames/1"


def default_cache_dir() -> Path:
    return Path(os.environ.get("CHIP_VLA_CACHE", Path.home() / ".cache" / "chip_vla"))


def cache_bytes(num_frames: int, image_size: int, n_cams: int = len(C.OBS_IMAGES)) -> int:
    """Bytes a cache of ``num_frames`` stereo frames at ``image_size`` px needs."""
    return int(num_frames) * n_cams * 3 * image_size * image_size


def fingerprint(reader: DatasetReader, keys: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for ep in reader.episodes:
        h.update(f"{ep.index}:{ep.length}".encode())
        for key in keys:
            ref = ep.videos[key]
            st = ref.path.stat()
            h.update(f"|{ref.path}:{ref.from_ts}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


class FrameCache:
    """Read access to a built cache; pickles without its memory map (safe for DataLoader workers)."""

    def __init__(self, path: Path, shape: tuple[int, ...]) -> None:
        self.path = Path(path)
        self.shape = tuple(shape)
        self._mm: np.memmap | None = None

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape))

    def array(self) -> np.memmap:
        if self._mm is None:
            self._mm = np.memmap(self.path, dtype=np.uint8, mode="r", shape=self.shape)
        return self._mm

    def __getitem__(self, i: int) -> np.ndarray:
        return self.array()[i]  # (n_cams, 3, H, W)

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "shape": self.shape, "_mm": None}

    @classmethod
    def build_or_open(cls, reader: DatasetReader, image_size: int, cache_dir: Path | None = None,
                      keys: tuple[str, ...] = C.OBS_IMAGES, threads: int | None = None) -> FrameCache:
        """Open the cache of ``reader``'s dataset at ``image_size`` px, decoding it first if needed."""
        cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        folder = cache_dir / hashlib.sha1(str(reader.root).encode()).hexdigest()[:16]
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"frames_{image_size}px"
        data_path, meta_path = folder / f"{stem}.u8", folder / f"{stem}.json"
        n = sum(ep.length for ep in reader.episodes)
        shape = (n, len(keys), 3, image_size, image_size)
        fp = fingerprint(reader, keys)
        want = {"format": CACHE_FORMAT, "root": str(reader.root), "fingerprint": fp, "shape": list(shape),
                "keys": list(keys)}
        if meta_path.exists() and data_path.exists():
            try:
                have = json.loads(meta_path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                have = {}
            if have == want and data_path.stat().st_size == int(np.prod(shape)):
                return cls(data_path, shape)
        meta_path.unlink(missing_ok=True)
        tmp = data_path.with_name(f".{data_path.name}.{os.getpid()}.tmp")
        try:
            out = np.memmap(tmp, dtype=np.uint8, mode="w+", shape=shape) if n else None
            starts = np.concatenate([[0], np.cumsum([ep.length for ep in reader.episodes])])

            def fill(job: tuple[int, int]) -> None:
                e, c = job
                ep = reader.episodes[e]
                frames = reader.read_frames(ep, keys[c], size=(image_size, image_size))  # (T, H, W, 3)
                out[starts[e]:starts[e + 1], c] = frames.transpose(0, 3, 1, 2)  # type: ignore[index]

            jobs = [(e, c) for e in range(len(reader.episodes)) for c in range(len(keys))]
            workers = threads or max(1, min(4, os.cpu_count() or 1))
            with cf.ThreadPoolExecutor(max_workers=workers) as pool:
                for _ in pool.map(fill, jobs):
                    pass
            if out is not None:
                out.flush()
                del out
            else:
                tmp.touch()
            os.replace(tmp, data_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        write_json_atomic(meta_path, want)
        return cls(data_path, shape)
