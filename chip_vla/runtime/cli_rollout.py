"""Run one autonomous trial of a policy on a task in sim: result, mp4 of both cameras + scene, rerun recording.

``chip-vla rollout --checkpoint runs/box --task box_lift --seed 1000 --video --rrd``

The trial is the evaluator's (:func:`chip_vla.tasks.evaluate.run_eval` with one trial): the same
success predicates, 120 s limit, ``eval_info.json``; ``--video`` writes
``OUT/videos/episode_000_seed_S.mp4`` and ``--rrd`` ``OUT/rrd/episode_000_seed_S.rrd`` (open with
``rerun FILE``). The policy is queried every ``--n-action-steps`` and its latency reported.
"""

from __future__ import annotations

import argparse
import sys

from chip_vla.runtime.policy_args import add_policy_arguments, policy_spec_from_args

HELP = "run one autonomous trial of a policy (checkpoint, ONNX, server or expert) on a task: result, mp4, .rrd"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task id (a file tasks/<id>.toml)")
    p.add_argument("--seed", type=int, default=1000, help="trial seed (demos use 0, 1, ...; evaluate on >= 1000)")
    p.add_argument("--out", default=None, help="output directory (default runs/rollout_<task>_seed<S>)")
    p.add_argument("--video", action="store_true", help="mp4: scene view + both head cameras, captions")
    p.add_argument("--rrd", action="store_true", help="rerun recording: cameras, targets, compliance, contact forces")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's time limit [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_policy_arguments(p)


def run(args: argparse.Namespace) -> int:
    from chip_vla.model.errors import ModelError
    from chip_vla.runtime.rollout import RolloutError
    from chip_vla.tasks import TaskError, load_task
    from chip_vla.tasks.evaluate import run_eval

    out = args.out or f"runs/rollout_{args.task}_seed{args.seed}"
    try:
        task = load_task(args.task)
        policy = policy_spec_from_args(args)
        info = run_eval(task, policy, trials=1, seed=args.seed, workers=1, out_dir=out, video=args.video,
                        progress=not args.no_progress, time_limit_s=args.time_limit, rrd=args.rrd, plot=False)
    except (TaskError, ValueError, RolloutError, ModelError) as e:
        print(f"chip-vla rollout: {e}", file=sys.stderr)
        return 2
    ep = info.per_episode[0]
    verdict = "SUCCESS" if ep.success else f"FAILED ({ep.failure_mode}{': ' + ep.reason if ep.reason else ''})"
    print(f"{task.id} seed {ep.seed} / {info.policy}: {verdict} at t={ep.time_s:.1f} s (progress {ep.max_reward:.2f}), "
          f"peak contact force L/R {ep.peak_contact_force_n[0]:.1f}/{ep.peak_contact_force_n[1]:.1f} N, "
          f"wall {ep.wall_s:.1f} s, assists {info.assists}")
    if ep.policy:
        lat = ep.policy_latency_ms or {}
        print(f"policy: {ep.policy['queries']} queries, latency p50 {lat.get('p50', float('nan')):.1f} ms "
              f"p95 {lat.get('p95', float('nan')):.1f} ms, {ep.policy['n_errors']} failed/rejected predictions")
    for what in (ep.video, ep.rrd):
        if what:
            print(f"wrote {what}")
    print(f"wrote {out}/eval_info.json")
    return 0
