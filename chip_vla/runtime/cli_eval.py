"""Evaluate a policy on a CHIP task: seeded trials, 120 s limit, eval_info.json + summary PNG (+ mp4s).

``chip-vla eval --policy expert --task box_lift --trials 20 --seed 0 --workers 2 --out runs/eval_expert_box``

Library: :func:`chip_vla.tasks.evaluate.run_eval` (this module only parses arguments). ``--policy
expert`` is the privileged scripted teleoperator of the task; ``--policy checkpoint --checkpoint DIR``
runs a fine-tuned chip_vla policy (``chip_vla.tasks.policy.CheckpointPolicy``) on the head cameras.
"""

from __future__ import annotations

import argparse
import sys

HELP = "evaluate a policy (scripted expert or checkpoint) on a task: seeded trials, eval_info.json, plots, videos"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task id (a file tasks/<id>.toml)")
    p.add_argument("--policy", default="expert", choices=("expert", "checkpoint"), help="action source")
    p.add_argument("--checkpoint", default=None, help="checkpoint or run directory (with --policy checkpoint)")
    p.add_argument("--trials", type=int, default=20, help="number of episodes; trial i uses seed + i")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (one sim each)")
    p.add_argument("--out", required=True, help="output directory (eval_info.json, eval_summary.png, videos/)")
    p.add_argument("--video", action="store_true", help="one mp4 per trial (scene view + both head cameras)")
    p.add_argument("--compliance", type=float, nargs=2, default=None, metavar=("LEFT", "RIGHT"),
                   help="expert only: fixed 1/k per hand [m/N] instead of the operator's choice (ablations)")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's time limit [s]")
    p.add_argument("--device", default="cpu", help="torch device of a checkpoint policy")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from chip_vla.tasks import TaskError, load_task
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    if args.trials < 1 or args.workers < 1:
        print("chip-vla eval: --trials and --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        task = load_task(args.task)
        policy = PolicySpec(kind=args.policy, checkpoint=args.checkpoint, device=args.device,
                            compliance=tuple(args.compliance) if args.compliance else None)
    except (TaskError, ValueError) as e:
        print(f"chip-vla eval: {e}", file=sys.stderr)
        return 2
    info = run_eval(task, policy, trials=args.trials, seed=args.seed, workers=args.workers, out_dir=args.out,
                    video=args.video, progress=not args.no_progress, time_limit_s=args.time_limit)
    a = info.aggregated
    lo, hi = a.pc_success_ci95
    print(f"{info.task} / {info.policy}: {a.pc_success:.1f} % success ({a.n_success}/{a.n_episodes}, Wilson 95 % "
          f"[{lo:.1f}, {hi:.1f}] %), mean time to success "
          f"{'-' if a.mean_success_time_s is None else f'{a.mean_success_time_s:.1f} s'}, failures {a.failure_modes}, "
          f"assists {info.assists}; wrote {args.out}/eval_info.json")
    return 0
