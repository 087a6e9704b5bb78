"""Benchmark of the CHIP tasks with the scripted teleoperator (issue 3, "Must show").

Prints a table, then ends with ONE JSON line (the last line of stdout):

* ``expert_success_<task>`` — success rate (fraction 0..1) of the scripted teleoperator over
  ``--trials`` seeded trials (seeds ``--seed`` .. ``--seed + trials - 1``), 120 s limit;
  ``mean_success_time_s_<task>`` — mean simulated time to success; ``failures_<task>`` — counts;
* ``expert_rtf`` — real-time factor (simulated s / wall s) of one full expert trial of each task
  without cameras, in this process on one core (mean over the tasks; per task too);
* ``record_rtf`` — the same with the stereo pair rendered at 20 Hz (as when recording demos);
  both after a warm-up trial of 0.5 s per task (``warmup_s``: numba's kernels loaded, the first GL context),
  which a collection worker pays once, not per episode; each timed trial includes building its scene;
  ``*_rtf_cpu`` — simulated s per CPU s of this process (render threads included): what an unloaded
  core gives, printed beside the wall figures with the load average (issue 15 targets: expert 8, record 2).

Evaluations run in ``--workers`` processes (``chip_vla.tasks.evaluate.run_eval``); the RTF trials run
afterwards in the main process. ``--reuse DIR`` reads ``DIR/<task>/eval_info.json`` written by an
earlier run of this bench (or ``chip-vla eval --out DIR/<task>``) instead of evaluating again.

Usage: ``python bench/tasks.py [--trials 20] [--workers 2] [--tasks box_lift,...] [--out runs/bench_tasks]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

TASKS = ("wipe_whiteboard", "hold_and_wipe", "box_lift")
TARGETS = {"expert_rtf": 8.0, "record_rtf": 2.0}  # issue 15 (>=)


def rtf_trial(task_id: str, seed: int, render: bool, time_limit_s: float | None = None) -> dict:
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import TrialConfig, run_trial
    from chip_vla.tasks.policy import PolicySpec

    t0, c0 = time.perf_counter(), time.process_time()
    r = run_trial(TrialConfig(task=load_task(task_id), policy=PolicySpec(), seed=seed, episode_ix=0, render=render,
                              time_limit_s=time_limit_s))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"task": task_id, "render": render, "sim_s": r.time_s, "wall_s": wall, "rtf": r.time_s / wall,
            "cpu_s": cpu, "rtf_cpu": r.time_s / cpu, "success": r.success, "load": os.getloadavg()[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--out", default="runs/bench_tasks")
    ap.add_argument("--reuse", default=None, help="read DIR/<task>/eval_info.json instead of evaluating")
    ap.add_argument("--rtf-seed", type=int, default=0)
    ap.add_argument("--no-rtf", action="store_true")
    args = ap.parse_args()
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    tasks = [t for t in args.tasks.split(",") if t]
    out: dict = {}
    rows = []
    for t in tasks:
        if args.reuse:
            d = json.loads((Path(args.reuse) / t / "eval_info.json").read_text())
            agg, n = d["aggregated"], d["aggregated"]["n_episodes"]
        else:
            info = run_eval(load_task(t), PolicySpec(), trials=args.trials, seed=args.seed, workers=args.workers,
                            out_dir=Path(args.out) / t)
            agg, n = info.to_dict()["aggregated"], info.aggregated.n_episodes
        out[f"expert_success_{t}"] = round(agg["pc_success"] / 100.0, 4)
        out[f"mean_success_time_s_{t}"] = (round(agg["mean_success_time_s"], 2)
                                           if agg["mean_success_time_s"] is not None else None)
        out[f"failures_{t}"] = agg["failure_modes"]
        lo, hi = agg["pc_success_ci95"]
        rows.append((t, n, agg["pc_success"], lo, hi, agg["mean_success_time_s"], agg["failure_modes"]))
    print(f"{'task':18s} {'n':>3s} {'success %':>9s} {'Wilson 95 %':>14s} {'t_success s':>11s}  failures")
    for t, n, pc, lo, hi, ts, fm in rows:
        print(f"{t:18s} {n:3d} {pc:9.1f} {f'[{lo:.0f}, {hi:.0f}]':>14s} {('-' if ts is None else f'{ts:.1f}'):>11s}  {fm}")
    if not args.no_rtf:
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(k, "1")
        # one-off costs of a fresh process (numba's kernels loaded from its disk cache, the first GL
        # context) are paid once per worker, not per episode: a 0.5 s trial of each task first, timed apart
        t0 = time.perf_counter()
        for t in tasks:
            rtf_trial(t, args.rtf_seed, True, time_limit_s=0.5)
        out["warmup_s"] = round(time.perf_counter() - t0, 2)
        print(f"warm-up (0.5 s trial of each task with the stereo pair, not counted): {out['warmup_s']:.1f} s wall")
        for render, key in ((False, "expert_rtf"), (True, "record_rtf")):
            rs = [rtf_trial(t, args.rtf_seed, render) for t in tasks]
            for r in rs:
                out[f"{key}_{r['task']}"] = round(r["rtf"], 3)
                out[f"{key}_cpu_{r['task']}"] = round(r["rtf_cpu"], 3)
                print(f"{key:10s} {r['task']:18s} sim {r['sim_s']:6.1f} s  wall {r['wall_s']:6.1f} s  rtf "
                      f"{r['rtf']:.2f}  cpu {r['cpu_s']:6.1f} s  rtf per CPU s {r['rtf_cpu']:.2f}  "
                      f"(success {r['success']}, load {r['load']:.2f})")
            out[key] = round(sum(r["rtf"] for r in rs) / len(rs), 3)
            out[f"{key}_cpu"] = round(sum(r["rtf_cpu"] for r in rs) / len(rs), 3)
            ok = "ok  " if out[key] >= TARGETS[key] else "MISS"
            print(f"{key:10s} mean {out[key]:.2f} {ok} (>= {TARGETS[key]:g}); per CPU s {out[f'{key}_cpu']:.2f}")
    out["trials"] = args.trials
    out["load_avg"] = [round(v, 2) for v in os.getloadavg()]
    out["cpu"] = platform.processor() or platform.machine()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
