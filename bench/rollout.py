"""Benchmark of the autonomous rollout (issue 6, "Must show"): closed-loop speed, policy latency, 20-trial eval.

Prints a table, then ends with ONE JSON line (the last line of stdout):

* ``rollout_rtf``: simulated seconds per wall second of the full closed loop on one core —
  physics + compliant controller + grasp/ink/contacts + stereo render (only when the policy is
  queried, every 8 steps) + policy inference (1 thread) — over ``--sim-seconds`` of one task
  episode; the evaluator's verdict is recorded but does not end the loop, so an early failure of
  the policy does not shorten the measurement (target >= 4).
* ``policy_latency_ms_p50`` / ``_p95``: the runner's query latency in that loop (steady state:
  the first, warm-up call is reported apart as ``policy_warmup_ms``). ``--runtime onnx`` (default, as
  ``chip-vla eval`` on a CPU) runs the cached ONNX export; ``--compare-torch`` adds the same loop with
  the torch checkpoint (``torch_`` prefixed figures). Measured after a 0.5 s warm-up episode
  (``rollout_warmup_s``: numba's kernels, the GL context, the ONNX session), which an evaluation worker
  pays once, not per trial.
* ``eval20_wall_s``: ``run_eval`` of 20 trials with the 120 s limit and ``--workers 2`` (target <= 300, issue 15),
  with the trials' mean simulated time (an untrained policy fails early, which makes it shorter).
* with ``--full``: ``success_<task>`` of a checkpoint per task (``--full-checkpoints task=DIR,...``).

The policy is ``--checkpoint`` (default ``checkpoints/hold_and_wipe``, the committed policy of that task). The
machine's load average is printed with the figures: on 2 shared cores they are noisy.

Usage: ``python bench/rollout.py [--checkpoint DIR] [--task hold_and_wipe] [--sim-seconds 30] [--no-eval20]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

TARGETS = {"rollout_rtf": (">=", 4.0), "eval20_wall_s": ("<=", 300.0)}  # issue 15


def closed_loop(checkpoint: str, task_id: str, seed: int, sim_seconds: float) -> dict:
    from chip_vla.runtime.rollout import make_runner
    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.success import Verdict

    # one-off costs of a fresh process (numba's kernels loaded from disk, the first GL context, the ONNX
    # session's first runs) are paid once per evaluation worker, not per episode: 0.5 s of a warm-up
    # episode first, timed apart
    t_w = time.perf_counter()
    runner = make_runner(checkpoint=checkpoint)
    env = TaskEnv(load_task(task_id))
    obs = env.reset(seed + 10_000)
    runner.reset(env, seed + 10_000)
    for _ in range(10):
        obs = env.step(runner.select_action(obs)).obs
    env.close()
    warmup_s = time.perf_counter() - t_w
    env = TaskEnv(load_task(task_id))
    obs = env.reset(seed)
    runner.reset(env, seed)
    verdicts: list[float] = []
    judge = env.evaluator.update

    def never_done(state):  # the loop runs the full sim_seconds; the first verdict is only recorded
        v = judge(state)
        if v.done and not verdicts:
            verdicts.append(env.time_s)
        return Verdict(False, False, None, v.progress)

    env.evaluator.update = never_done
    steps = int(round(sim_seconds * 20))
    t0 = time.perf_counter()
    for _ in range(steps):
        res = env.step(runner.select_action(obs))
        if res.failure_mode == "nan":
            break
        obs = res.obs
    wall = time.perf_counter() - t0
    lat = runner.latency
    env.close()
    return {"rollout_rtf": env.time_s / wall, "policy_latency_ms_p50": lat.get("p50"),
            "policy_latency_ms_p95": lat.get("p95"), "policy_warmup_ms": lat.get("warmup"),
            "rollout_queries": runner.queries, "rollout_sim_s": round(env.time_s, 2), "rollout_warmup_s": warmup_s,
            "rollout_verdict_at_s": verdicts[0] if verdicts else None}


def eval20(checkpoint: str, task_id: str, workers: int, trials: int, runtime: str) -> dict:
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    t0 = time.perf_counter()
    info = run_eval(load_task(task_id), PolicySpec(kind="checkpoint", checkpoint=checkpoint, runtime=runtime),
                    trials=trials, seed=1000, workers=workers, out_dir=REPO / "runs" / "bench_rollout_eval20", plot=False)
    wall = time.perf_counter() - t0
    sim = [e.time_s for e in info.per_episode]
    return {"eval20_wall_s": wall, "eval20_trials": trials, "eval20_mean_trial_sim_s": float(np.mean(sim)),
            "eval20_pc_success": info.aggregated.pc_success,
            "eval20_failures": dict(info.aggregated.failure_modes)}


def full(spec: str, workers: int, runtime: str) -> dict:
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    out = {}
    for item in spec.split(","):
        task_id, _, ck = item.partition("=")
        info = run_eval(load_task(task_id), PolicySpec(kind="checkpoint", checkpoint=ck, runtime=runtime), trials=20,
                        seed=1000, workers=workers, out_dir=REPO / "runs" / f"bench_rollout_full_{task_id}", plot=False)
        out[f"success_{task_id}"] = info.aggregated.pc_success
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "hold_and_wipe"),
                    help="run or checkpoint directory (default: the committed checkpoints/hold_and_wipe)")
    ap.add_argument("--task", default="hold_and_wipe")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--sim-seconds", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--no-eval20", action="store_true")
    ap.add_argument("--runtime", default="onnx", choices=("onnx", "torch"),
                    help="how the checkpoint runs (as `chip-vla eval --runtime`; onnx is the CPU default)")
    ap.add_argument("--compare-torch", action="store_true",
                    help="also measure the closed loop with the torch runtime (torch_ prefixed figures)")
    ap.add_argument("--full", action="store_true", help="success over 20 trials per task (needs --full-checkpoints)")
    ap.add_argument("--full-checkpoints", default="", help="task=DIR,task=DIR")
    a = ap.parse_args()
    if not Path(a.checkpoint).exists():
        print(f"bench/rollout.py: no checkpoint at {a.checkpoint}; pass --checkpoint (a run of `chip-vla finetune`, or `make demo`'s outputs/demo/run)",
              file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    load0 = os.getloadavg()
    res: dict = {"task": a.task, "checkpoint": a.checkpoint}
    policy = a.checkpoint
    if a.runtime == "onnx":
        from chip_vla.model.onnx_policy import cached_onnx

        policy = str(cached_onnx(a.checkpoint))
    res["runtime"] = a.runtime
    res.update(closed_loop(policy, a.task, a.seed, a.sim_seconds))
    if a.compare_torch and a.runtime != "torch":
        res.update({f"torch_{k}": v for k, v in closed_loop(a.checkpoint, a.task, a.seed, a.sim_seconds).items()})
    if not a.no_eval20:
        res.update(eval20(a.checkpoint, a.task, a.workers, a.trials, a.runtime))
    if a.full:
        res.update(full(a.full_checkpoints, a.workers, a.runtime))
    res["loadavg_1m_start"], res["loadavg_1m_end"] = round(load0[0], 2), round(os.getloadavg()[0], 2)
    res["cpus"] = os.cpu_count()
    print(f"{'figure':32s} {'value':>14s}  target")
    for k, v in res.items():
        tgt = TARGETS.get(k)
        t = "" if tgt is None else f"{tgt[0]} {tgt[1]}"
        print(f"{k:32s} {v:14.3f}  {t}" if isinstance(v, float) else f"{k:32s} {v!s:>14s}  {t}")
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
