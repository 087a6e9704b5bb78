"""Profile of the stereo render (issue 15): where a 128 px pair's time goes, and what each fast-path change gives.

On a task scene (default ``hold_and_wipe`` seed 0), in this process: CPU and wall ms per pair for the
reference path (``StereoRenderer(fast=False)``), the plane-grid change alone, and the full fast path
(plane grid + frustum culling); the stages of one fast pair (``mjv_updateScene``, culling, ``mjr_render``
per eye, ``mjr_readPixels``); the pixel difference of each path to the reference. CPU time includes
llvmpipe's threads (``LP_NUM_THREADS``; run the bench under different values to compare them).

Prints a table, then ONE JSON line. Usage: ``python bench/render.py [--task T] [--seed S] [--pairs N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def _time(fn, n: int) -> tuple[float, float]:
    fn()
    c, w = time.process_time(), time.perf_counter()
    for _ in range(n):
        fn()
    return (time.process_time() - c) / n * 1e3, (time.perf_counter() - w) / n * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="hold_and_wipe")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pairs", type=int, default=20, help="pairs per timing")
    a = ap.parse_args()
    import chip_vla  # noqa: F401, I001 - MUJOCO_GL before mujoco

    # isort: split
    import mujoco
    from controller_timing import task_scene

    from chip_vla.runtime.sim.render import StereoRenderer

    g1, d = task_scene(a.task, a.seed)
    paths = {"reference": StereoRenderer(g1, fast=False), "plane_grid": StereoRenderer(g1),
             "plane_grid_cull": StereoRenderer(g1)}
    paths["plane_grid"]._culler = None
    ref = paths["reference"].stereo(d)
    out: dict = {"task": a.task, "seed": a.seed, "size": list(ref[0].shape), "lp_num_threads":
                 os.environ.get("LP_NUM_THREADS"), "faces": int(g1.model.mesh_facenum.sum())}
    print(f"{'path':16s} {'CPU ms/pair':>11s} {'wall ms/pair':>12s} {'mean |diff|':>11s}")
    for name, r in paths.items():
        img = r.stereo(d)
        diff = float(np.mean([np.abs(x.astype(int) - y.astype(int)).mean() for x, y in zip(img, ref, strict=True)]))
        cpu, wall = _time(lambda r=r: r.stereo(d), a.pairs)
        out[f"{name}_cpu_ms"], out[f"{name}_wall_ms"], out[f"{name}_mean_abs_diff"] = cpu, wall, diff
        print(f"{name:16s} {cpu:11.2f} {wall:12.2f} {diff:11.4f}")
    r = paths["plane_grid_cull"]
    r._check_open()
    h, w = r.stereo_size
    rect = mujoco.MjrRect(0, 0, w, h)
    buf = np.empty((h, w, 3), np.uint8)
    stages = {
        "update_scene": lambda: r._update(d, "left"),
        "update_and_cull": lambda: (r._update(d, "left"), r._culler.cull(r._scene, d)),
        "mjr_render_one_eye": lambda: mujoco.mjr_render(rect, r._scene, r._ctx),
        "read_pixels": lambda: mujoco.mjr_readPixels(buf, None, rect, r._ctx),
    }
    print(f"\nstages of a fast pair ({r._culler.culled} geoms culled):")
    for name, fn in stages.items():
        cpu, wall = _time(fn, 4 * a.pairs)
        out[f"stage_{name}_cpu_ms"] = cpu
        print(f"{name:20s} CPU {cpu:8.3f} ms  wall {wall:8.3f} ms")
    out["fps_cpu_fast"] = 1e3 / out["plane_grid_cull_cpu_ms"]
    out["fps_cpu_reference"] = 1e3 / out["reference_cpu_ms"]
    out["load_avg_1min"] = os.getloadavg()[0]
    print(f"\nper CPU second: reference {out['fps_cpu_reference']:.1f} pairs/s, fast {out['fps_cpu_fast']:.1f} pairs/s; "
          f"load average {out['load_avg_1min']:.2f} on {os.cpu_count()} CPUs")
    for r in paths.values():
        r.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
