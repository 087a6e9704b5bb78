"""Inference latency of one action chunk: torch vs onnxruntime, batch 1, 1 thread, default config.

A chunk is the whole prediction: VL tokens once, 4 Euler steps of the DiT over 16 steps,
un-normalisation and post-processing. Both policies are called through the same
``predict_action_chunk`` API on the same observation and noise.

    .venv/bin/python bench/inference.py [--checkpoint runs/NAME] [--iters 200] [--vision effnet|cnn]

The full observation -> chunk path: with ``vision_backbone="effnet"`` the frozen EfficientNet-Lite0
runs inside the graph on the uint8 stereo pair at the policy's image size (encoder included).

Prints a table, then ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from chip_vla import layout  # noqa: E402
from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE, BATCH_STATE_HISTORY  # noqa: E402
from chip_vla.model.checkpoint import load_policy  # noqa: E402
from chip_vla.model.configuration_chip_vla import ChipVLAConfig  # noqa: E402
from chip_vla.model.modeling_chip_vla import ChipVLAPolicy  # noqa: E402
from chip_vla.model.onnx_policy import OnnxPolicy, export_onnx  # noqa: E402
from chip_vla.model.processor_chip_vla import NormStats  # noqa: E402

TARGET_ONNX_P50_MS = 25.0


def _timings(fn, iters: int, warmup: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Wall and process-CPU milliseconds per call (CPU time is what one dedicated core would take
    when other processes share the machine; both backends run on the calling thread)."""
    for _ in range(warmup):
        fn()
    wall, cpu = np.empty(iters), np.empty(iters)
    for i in range(iters):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall[i], cpu[i] = (time.perf_counter() - t0) * 1000.0, (time.process_time() - c0) * 1000.0
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=None, help="run/checkpoint dir (default: fresh default config)")
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--vision", choices=("effnet", "cnn"), default="effnet",
                    help="without --checkpoint: the vision backbone of the fresh default config")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    if args.checkpoint is not None:
        policy = load_policy(args.checkpoint)
    else:
        stats = NormStats(np.full(layout.STATE_DIM, -1.0), np.full(layout.STATE_DIM, 1.0),
                          np.full(layout.ACTION_DIM, -1.0), np.full(layout.ACTION_DIM, 1.0))
        vis = dict(vision_backbone="effnet", image_tokens_per_camera=9) if args.vision == "effnet" else \
            dict(vision_backbone="cnn", image_tokens_per_camera=36)
        policy = ChipVLAPolicy.create(ChipVLAConfig(**vis), stats, ["wipe the whiteboard"])
    policy.eval()
    cfg = policy.config
    with tempfile.TemporaryDirectory() as d:
        report = export_onnx(policy, Path(d) / "policy.onnx")
        onnx = OnnxPolicy.load(Path(d) / "policy.onnx", threads=1)
        g = torch.Generator().manual_seed(0)
        obs = {BATCH_IMAGES: torch.randint(0, 256, (1, cfg.n_cameras, 3, cfg.image_size, cfg.image_size),
                                           generator=g, dtype=torch.uint8),
               BATCH_STATE: torch.rand(1, cfg.state_dim, generator=g) * 2 - 1,
               BATCH_INSTRUCTION: cfg.instructions[0]}
        if cfg.state_history:
            obs[BATCH_STATE_HISTORY] = torch.rand(1, len(cfg.state_history), cfg.state_dim, generator=g) * 2 - 1
        noise = torch.randn(1, cfg.chunk_size, cfg.action_dim, generator=g)
        t_torch, c_torch = _timings(lambda: policy.predict_action_chunk(obs, noise=noise), args.iters)
        t_onnx, c_onnx = _timings(lambda: onnx.predict_action_chunk(obs, noise=noise), args.iters)
    res = {
        "torch_chunk_ms_p50": round(float(np.percentile(t_torch, 50)), 3),
        "torch_chunk_ms_p99": round(float(np.percentile(t_torch, 99)), 3),
        "onnx_chunk_ms_p50": round(float(np.percentile(t_onnx, 50)), 3),
        "onnx_chunk_ms_p99": round(float(np.percentile(t_onnx, 99)), 3),
        "torch_chunk_cpu_ms_p50": round(float(np.percentile(c_torch, 50)), 3),
        "onnx_chunk_cpu_ms_p50": round(float(np.percentile(c_onnx, 50)), 3),
        "torch_over_onnx_p50": round(float(np.percentile(t_torch, 50) / np.percentile(t_onnx, 50)), 3),
        "params_m": round(policy.num_parameters() / 1e6, 3),
        "parity_max_abs_diff": report["max_abs_diff"],
        "batch": 1, "chunk": cfg.chunk_size, "flow_steps": cfg.num_inference_steps, "threads": 1,
        "image_size": cfg.image_size, "vision_backbone": cfg.vision_backbone,
        "image_tokens_per_camera": cfg.image_tokens_per_camera, "hidden_size": cfg.hidden_size, "num_layers": cfg.num_layers,
        "target_onnx_p50_ms": TARGET_ONNX_P50_MS,
        "meets_target": bool(np.percentile(t_onnx, 50) <= TARGET_ONNX_P50_MS),
        "iters": args.iters,
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(f"{'backend':<8} {'p50 [ms]':>10} {'p99 [ms]':>10} {'CPU p50 [ms]':>13}")
    for b in ("torch", "onnx"):
        print(f"{b:<8} {res[b + '_chunk_ms_p50']:>10.2f} {res[b + '_chunk_ms_p99']:>10.2f} "
              f"{res[b + '_chunk_cpu_ms_p50']:>13.2f}")
    print(f"params {res['params_m']} M, torch/onnx {res['torch_over_onnx_p50']}x, parity {res['parity_max_abs_diff']:.2e}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
