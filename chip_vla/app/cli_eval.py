"""Evaluate a policy on a CHIP task: seeded trials, 120 s limit, eval_info.json + summary PNG (+ mp4s).

``chip-vla eval --task box_lift --trials 20 --seed 1000 --workers 2 --out runs/eval_box --checkpoint runs/box``

Library: :func:`chip_vla.tasks.evaluate.run_eval` (this module only parses arguments). Without a
checkpoint the action source is the privileged scripted teleoperator of the task; ``--checkpoint
DIR|FILE.onnx`` runs a fine-tuned chip_vla policy on the head cameras through
:class:`chip_vla.runtime.rollout.PolicyRunner`; ``--policy-server URL`` takes the chunks from a
policy server. Use seeds >= 1000 for learned policies (demonstrations are recorded on 0, 1, ...).
``--executor ray [--ray-address auto|HOST:PORT]`` runs the trials on a Ray cluster (docs/scale.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from chip_vla.app import policy_args as pa
from chip_vla.runtime.executor import add_executor_arguments

HELP = "evaluate a policy (scripted expert or checkpoint) on a task: seeded trials, eval_info.json, plots, videos"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task id (a file chip_vla/tasks/specs/<id>.toml)")
    p.add_argument("--trials", type=int, default=20, help="number of episodes; trial i uses seed + i")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel workers, one sim each (with --executor ray and no --ray-address: the CPUs of the "
                        "one-machine cluster)")
    p.add_argument("--out", required=True, help="output directory (eval_info.json, eval_summary.png, videos/); "
                   "must be new or empty")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out if chip_vla wrote it: the new evaluation is written beside it and swapped in "
                        "when finished (a kill keeps the old one); any other folder is refused untouched")
    pa.add_trial_output_arguments(p)
    pa.add_policy_arguments(p)
    pa.add_controller_arguments(p)
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.atomic import output_dir
    from chip_vla.errors import ChipVlaError
    from chip_vla.runtime.executor import ExecutorSpec
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval

    if args.trials < 1 or args.workers < 1:
        print("chip-vla eval: --trials and --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        task = load_task(args.task)
        policy = pa.policy_spec_from_args(args)
        executor = ExecutorSpec(kind=args.executor, workers=args.workers, ray_address=args.ray_address)
        controller = pa.controller_choice_from_args(args)
        with output_dir(args.out, overwrite=args.overwrite, kind="eval") as where:
            info = run_eval(task, policy, trials=args.trials, seed=args.seed, workers=args.workers, out_dir=where,
                            video=args.video, progress=not args.no_progress, time_limit_s=args.time_limit,
                            rrd=args.rrd, executor=executor, controller=controller)
            if where != Path(args.out).absolute():  # paths in eval_info.json name the sibling that becomes --out
                info_file = where / "eval_info.json"
                if info_file.is_file():
                    info_file.write_text(info_file.read_text(encoding="utf-8").replace(str(where), str(
                        Path(args.out).absolute())), encoding="utf-8")
    except (ChipVlaError, ValueError) as e:  # all raised before the first trial
        print(f"chip-vla eval: {e}", file=sys.stderr)
        return 2
    a = info.aggregated
    lo, hi = a.pc_success_ci95
    print(f"{info.task} / {info.policy}: {a.pc_success:.1f} % success ({a.n_success}/{a.n_episodes}, Wilson 95 % "
          f"[{lo:.1f}, {hi:.1f}] %), mean time to success "
          f"{'-' if a.mean_success_time_s is None else f'{a.mean_success_time_s:.1f} s'}, failures {a.failure_modes}, "
          f"assists {info.assists}, executor {args.executor} (retries {info.execution['retries']}, worker_lost "
          f"{info.execution['worker_lost']}); wrote {args.out}/eval_info.json")
    return 0
