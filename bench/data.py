"""Data-layer throughput: recording (incl. stereo encoding), the training loader, and loader ÷ model.

* ``record_fps``: frames/s written by ``record_episodes`` from the synthetic source at the
  given resolution — rendering, validation, stereo video encoding and the per-episode LeRobot
  session included (the source's own rendering rate is reported beside it);
* ``loader_samples_per_s``: ``ChunkDataset`` (frame cache) through a ``DataLoader`` with batch 64,
  2 workers, shuffled, after one warm-up pass of the workers;
* ``loader_vs_model``: that throughput divided by the training throughput (forward + backward +
  AdamW step, batch 64) of ``chip_vla.model`` at its default config, measured on one fixed batch
  on the same machine; null with a reason when the model cannot be built.

    .venv/bin/python bench/data.py [--episodes 6] [--frames 100] [--image-size 96] [--model-steps 4]

Prints a table, then ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from chip_vla import constants as C  # noqa: E402
from chip_vla.data.frame_cache import cache_bytes  # noqa: E402
from chip_vla.data.recorder import EpisodeSpec, RecorderConfig, record_episodes  # noqa: E402
from chip_vla.data.synthetic import SyntheticSource  # noqa: E402
from chip_vla.data.training import ChunkDataset  # noqa: E402


def source_fps(src: SyntheticSource, n: int = 3) -> float:
    t0 = time.perf_counter()
    frames = sum(1 for k in range(n) for _ in src(EpisodeSpec(k, k, k)))
    return frames / (time.perf_counter() - t0)


def loader_throughput(ds: ChunkDataset, batch: int, workers: int, batches: int) -> float:
    dl = torch.utils.data.DataLoader(ds, batch_size=batch, num_workers=workers, shuffle=True, drop_last=True,
                                     generator=torch.Generator().manual_seed(0))
    it = iter(dl)
    for _ in range(min(2 * max(workers, 1), batches)):  # warm-up: start workers, touch the cache
        next(it)
    n, t0 = 0, time.perf_counter()
    for _ in range(batches):
        try:
            b = next(it)
        except StopIteration:
            it = iter(dl)
            b = next(it)
        n += b[C.BATCH_IMAGES].shape[0]
    rate = n / (time.perf_counter() - t0)
    del it  # stop the workers before the next measurement
    return rate


def model_throughput(ds: ChunkDataset, batch: int, steps: int) -> tuple[float | None, str]:
    """Training samples/s of chip_vla.model's default config on one fixed batch, or (None, reason)."""
    try:
        from chip_vla.model.configuration_chip_vla import ChipVLAConfig
        from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
        from chip_vla.model.processor_chip_vla import NormStats
    except Exception as e:  # noqa: BLE001 - report any reason the model is unavailable
        return None, f"chip_vla.model not importable ({type(e).__name__}: {e})"
    try:
        cfg = ChipVLAConfig(image_size=ds.image_size)
        policy = ChipVLAPolicy.create(cfg, NormStats.from_dataset_stats(ds.stats), ds.instructions)
        policy.to("cuda" if torch.cuda.is_available() else "cpu").train()
        dl = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, generator=torch.Generator().manual_seed(1))
        b = next(iter(dl))
        opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)

        def step() -> None:
            loss, _ = policy(b)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if torch.cuda.is_available():
                torch.cuda.synchronize()

        step()  # warm-up
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        return batch * steps / (time.perf_counter() - t0), f"ChipVLAConfig() defaults, {steps} timed steps"
    except Exception as e:  # noqa: BLE001
        return None, f"model step failed ({type(e).__name__}: {e})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=200, help="frames per episode")
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--vcodec", default="libsvtav1", help="recording codec (libsvtav1 = LeRobot's default, h264)")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batches", type=int, default=40, help="timed loader batches")
    ap.add_argument("--model-steps", type=int, default=4)
    ap.add_argument("--no-model", action="store_true")
    args = ap.parse_args()
    s = args.image_size
    import lerobot.datasets  # noqa: F401  (a one-off ~10 s import; not part of the recording rate)

    load_start = os.getloadavg()[0]
    src = SyntheticSource(frames_per_episode=args.frames, image_size=s)
    with tempfile.TemporaryDirectory() as d:
        root = Path(d) / "bench"
        cfg = RecorderConfig(task_id="bench", instruction="bench", image_size=(s, s), vcodec=args.vcodec)
        rec = record_episodes(src, root, args.episodes, cfg)
        sfps = source_fps(src)
        t0 = time.perf_counter()
        ds = ChunkDataset(root, split="all", image_size=s, cache_dir=Path(d) / "cache")
        cache_build_s = time.perf_counter() - t0
        loader0 = loader_throughput(ds, args.batch_size, 0, max(args.batches // 4, 5))
        loader = loader_throughput(ds, args.batch_size, args.workers, args.batches)
        model_sps, why = (None, "--no-model") if args.no_model else model_throughput(ds, args.batch_size,
                                                                                     args.model_steps)
        disk = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    frames = rec.frames_written
    res = {
        "record_fps": round(rec.record_fps, 1),
        "loader_samples_per_s": round(loader, 1),
        "loader_vs_model": round(loader / model_sps, 2) if model_sps else None,
        "loader_vs_model_reason": why,
        "model_train_samples_per_s": round(model_sps, 2) if model_sps else None,
        "source_render_fps": round(sfps, 1),
        "loader_samples_per_s_0_workers": round(loader0, 1),
        "cache_build_frames_per_s": round(frames / cache_build_s, 1),
        "dataset_bytes_per_frame": round(disk / frames),
        "cache_bytes_per_frame": cache_bytes(1, s),
        "cache_gb_400_episodes_60s": round(cache_bytes(400 * 60 * C.FPS, s) / 1e9, 1),
        "image_size": s, "episodes": args.episodes, "frames": frames, "vcodec": args.vcodec,
        "batch_size": args.batch_size, "workers": args.workers, "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(), "device_model": "cuda" if torch.cuda.is_available() else "cpu",
        "load_avg_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)],  # other processes on the machine
        "python": sys.version.split()[0], "numpy": np.__version__,
    }
    rows = [("record (synthetic source, stereo encode, write)", f"{res['record_fps']} frames/s"),
            ("  source rendering alone", f"{res['source_render_fps']} frames/s"),
            ("frame cache build (decode + resize)", f"{res['cache_build_frames_per_s']} frames/s"),
            (f"loader batch {args.batch_size}, {args.workers} workers", f"{res['loader_samples_per_s']} samples/s"),
            ("loader, 0 workers", f"{res['loader_samples_per_s_0_workers']} samples/s"),
            ("model train step (default config)", f"{res['model_train_samples_per_s']} samples/s ({why})"),
            ("loader / model", f"{res['loader_vs_model']} (target >= 3)"),
            ("dataset on disk", f"{res['dataset_bytes_per_frame']} B/frame"),
            ("frame cache", f"{res['cache_bytes_per_frame']} B/frame; 400 x 60 s episodes: "
                            f"{res['cache_gb_400_episodes_60s']} GB")]
    w = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"{a:<{w}}  {b}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
