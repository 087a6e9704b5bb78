"""Training throughput at the default config: samples/s and the share of step time spent waiting for data.

Records a synthetic dataset at the default resolution (or uses ``--dataset``), then runs the real
fine-tune loop (ChunkDataset -> DataLoader -> AdamW step) for ``--steps`` steps and averages the
logged windows after the first (warm-up) one — twice in the same run: the default head on cached
frozen EfficientNet-Lite0 tokens (``train_samples_per_s``; the cache is built first and its build
time reported) and the same head with the from-scratch CNN (``train_samples_per_s_cnn``). It also counts the
FLOPs of one step and this core's matmul rate: ``samples_per_s_matmul_bound`` is what a step made only of
peak-rate matmuls would reach (the ceiling for this head on this core).

    .venv/bin/python bench/train.py --threads 1 [--dataset DIR] [--steps 40] [--batch-size 64] [--num-workers 1]

Prints a table, then ONE JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

from chip_vla.model.configuration_chip_vla import RunConfig, cpu_preset  # noqa: E402
from chip_vla.train.data_bridge import load_training_data  # noqa: E402
from chip_vla.train.run_logs import TRAIN_CSV, read_csv  # noqa: E402
from chip_vla.train.training import finetune  # noqa: E402


def flop_bound(model_cfg, batch: int) -> tuple[float, float]:
    """(GFLOP of one training step of the head on cached tokens, this core's sgemm GFLOP/s).

    The step's FLOPs come from ``torch.utils.flop_counter`` (forward + backward at ``batch``); the sgemm
    rate from a 1600x256x1024 matmul (the DiT's feed-forward shape), so ``batch / (gflop / rate)`` is the
    samples/s a step of nothing but peak-rate matmuls would reach.
    """
    from torch.utils.flop_counter import FlopCounterMode

    from chip_vla.model.modeling_chip_vla import ChipVLAModel

    cfg = dataclasses.replace(model_cfg, text_encoder="learned", text_feature_dim=64, instructions=("x",))
    m = ChipVLAModel(cfg).train()
    P, C = cfg.image_tokens_per_camera, m.images.proj.in_features
    args = (torch.randn(batch, cfg.n_cameras, P, C), torch.randn(batch, 64), torch.randn(batch, cfg.state_dim),
            torch.randn(batch, cfg.chunk_size, cfg.action_dim), torch.zeros(batch, cfg.chunk_size, dtype=torch.bool),
            torch.zeros(batch, dtype=torch.long))
    fc = FlopCounterMode(display=False)
    with fc:
        m.compute_loss(*args).backward()
    a, w = torch.randn(1600, 256), torch.randn(256, 1024)
    for _ in range(5):
        a @ w
    t0, n = time.perf_counter(), 50
    for _ in range(n):
        a @ w
    return fc.get_total_flops() / 1e9, 2 * 1600 * 256 * 1024 * n / (time.perf_counter() - t0) / 1e9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, default=None, help="chip_vla dataset (default: record a synthetic one)")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--num-workers", type=int, default=None)
    ap.add_argument("--window", type=int, default=10, help="log window [steps]; the first window is warm-up")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default, one per core)")
    args = ap.parse_args()
    model, train = cpu_preset()
    models = {"effnet": dataclasses.replace(model, vision_backbone="effnet", image_tokens_per_camera=9),
              "cnn": dataclasses.replace(model, vision_backbone="cnn", image_tokens_per_camera=36)}
    train = type(train)(**{**train.__dict__, "steps": args.steps, "log_every": args.window,
                           "save_every": args.steps * args.window, "val_every": args.steps * 10,
                           "batch_size": args.batch_size or train.batch_size,
                           "num_workers": train.num_workers if args.num_workers is None else args.num_workers,
                           "device": "auto", "torch_threads": args.threads})
    with tempfile.TemporaryDirectory() as d:
        root = args.dataset
        t0 = time.perf_counter()
        if root is None:
            from chip_vla.data.synthetic import make_synthetic_dataset

            root = make_synthetic_dataset(Path(d) / "synthetic", n_episodes=10, frames_per_episode=60,
                                          image_size=model.image_size, seed=0)
        record_s = time.perf_counter() - t0
        out: dict[str, dict] = {}
        for tag, m in models.items():
            t0 = time.perf_counter()
            data = load_training_data([root], m, train, cache_dir=Path(d) / "cache", progress=False)
            prep_s = time.perf_counter() - t0
            data.val = None  # throughput only
            torch.manual_seed(0)
            t0, c0 = time.perf_counter(), time.process_time()
            finetune(Path(d) / f"run_{tag}", data, RunConfig(model=m, train=train), progress=False)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rows = read_csv(Path(d) / f"run_{tag}" / TRAIN_CSV)
            timed = rows[1:] or rows
            out[tag] = {"rows": rows, "sps": sum(r["samples_per_s"] for r in timed) / len(timed),
                        "wait": sum(r["data_wait_frac"] for r in timed) / len(timed), "wall": wall, "cpu": cpu,
                        "prep_s": prep_s, "timed": len(timed), "load": os.getloadavg()[0]}
    e, c = out["effnet"], out["cnn"]
    gflop, sgemm = flop_bound(models["effnet"], train.batch_size)
    sps, wait, wall, cpu = e["sps"], e["wait"], e["wall"], e["cpu"]
    res = {
        "train_samples_per_s": round(sps, 2),
        "train_samples_per_s_cnn": round(c["sps"], 2),
        "speedup_vs_cnn": round(sps / c["sps"], 2),
        "data_wait_frac": round(wait, 4),
        "data_wait_frac_cnn": round(c["wait"], 4),
        "feature_cache_build_s": round(e["prep_s"], 1),
        "step_s": round(train.batch_size / sps, 4),
        "step_s_cnn": round(train.batch_size / c["sps"], 4),
        "target_train_samples_per_s": 150,
        "step_gflop": round(gflop, 2),  # forward + backward of the head on cached tokens
        "sgemm_gflops": round(sgemm, 1),  # this core's matmul rate
        "samples_per_s_matmul_bound": round(train.batch_size * sgemm / gflop, 1),  # all FLOPs at the sgemm rate
        "load_avg_1min_cnn": round(c["load"], 2),
        "batch_size": train.batch_size,
        "num_workers": train.num_workers,
        "torch_threads": torch.get_num_threads(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "device": "cuda" if torch.cuda.is_available() else "cpu",
        "image_size": model.image_size,
        "steps": args.steps,
        "timed_steps": args.window * e["timed"],
        "run_wall_s": round(wall, 1),
        "main_cpu_s_per_step": round(cpu / args.steps, 3),  # CPU time of the training process (not the workers)
        "dataset_record_s": round(record_s, 1),
        "target_data_wait_frac": 0.1,
    }
    print(f"{'vision':>7} {'step':>6} {'samples/s':>10} {'data wait':>10}")
    for tag, o in out.items():
        for r in o["rows"]:
            print(f"{tag:>7} {int(r['step']):>6} {r['samples_per_s']:>10.1f} {r['data_wait_frac']:>10.3f}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
