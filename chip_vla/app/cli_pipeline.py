"""The whole pipeline on an embedded default: collect expert demos -> fine-tune -> evaluate -> report.

``chip-vla demo`` (what ``make demo`` runs): 12 demonstrations of ``hold_and_wipe``, 400 CPU
fine-tune steps, 4 autonomous trials with the 2-minute limit, the per-phase compliance metric,
``outputs/demo/report.md``. When the repository has a committed policy for the task
(``checkpoints/<task>``, trained at a larger scale), it is evaluated on the same trials and reported
beside the fresh one (``--compare``). About 15–25 minutes on 2 cores; rerunning continues an
interrupted run. Library: :func:`chip_vla.app.pipeline.run_pipeline`. The compliance demo of the
controller alone is ``chip-vla compliance-demo``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "the whole pipeline on a small default: collect demos, fine-tune, evaluate autonomously, report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from chip_vla.app.pipeline import PipelineConfig

    d = PipelineConfig()
    p.add_argument("--task", default=d.task, help="task id")
    p.add_argument("--demos", type=int, default=d.demos, help="successful expert demonstrations to record")
    p.add_argument("--steps", type=int, default=d.train_steps, help="fine-tune optimiser steps")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="fine-tune batch size")
    p.add_argument("--trials", type=int, default=d.eval_trials, help="autonomous evaluation trials")
    p.add_argument("--eval-seed", type=int, default=d.eval_seed, help="seed of the first trial (>= 1000)")
    p.add_argument("--workers", type=int, default=d.workers, help="sim worker processes (collect, eval)")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's time limit [s]")
    p.add_argument("--out", default="outputs/demo", help="output directory (rerun to continue an interrupted run)")
    p.add_argument("--keep-failures", action="store_true", help="train on failed demonstrations too (smoke runs)")
    p.add_argument("--no-video", action="store_true", help="no per-trial mp4")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--compare", default="auto", metavar="CKPT",
                   help="also evaluate this trained policy on the same trials (auto: the repository's "
                        "checkpoints/<task> when it exists; none: skip)")


def _committed(spec: str, task: str) -> str | None:
    """--compare: 'none', a path, or 'auto' = checkpoints/<task> of the source tree when it exists."""
    if spec == "none":
        return None
    if spec != "auto":
        if not Path(spec).exists():
            raise ValueError(f"--compare {spec}: no such checkpoint or run directory (or pass --compare none)")
        return spec
    here = Path(__file__).resolve().parents[2] / "checkpoints" / task
    return str(here) if (here / "model.safetensors").exists() else None


def run(args: argparse.Namespace) -> int:
    from chip_vla.app.pipeline import PipelineConfig, PipelineError, run_pipeline
    from chip_vla.tasks import TaskError

    try:
        cfg = PipelineConfig(task=args.task, demos=args.demos, train_steps=args.steps, batch_size=args.batch_size,
                             eval_trials=args.trials, eval_seed=args.eval_seed, workers=args.workers,
                             time_limit_s=args.time_limit, video=not args.no_video, keep_failures=args.keep_failures,
                             progress=not args.no_progress, committed_checkpoint=_committed(args.compare, args.task))
        r = run_pipeline(cfg, args.out)
    except (TaskError, ValueError, PipelineError) as e:
        print(f"chip-vla demo: {e}", file=sys.stderr)
        return 2
    e = r["eval"]
    c = r.get("committed")
    if c:
        print(f"\nthe committed policy {c['checkpoint']}: {c['n_success']}/{c['n_episodes']} on the same trials "
              f"({c['pc_success']:.0f} %)")
    print(f"\n{r['task']}: {e['n_success']}/{e['n_episodes']} autonomous trials succeeded ({e['pc_success']:.0f} %) "
          f"after {r['collect']['episodes']} demonstrations and {r['finetune']['steps']} fine-tune steps; "
          f"total {r['wall']['total_s'] / 60:.1f} min.")
    print(f"This is a small-scale run on a CPU (the paper: 200-400 demos, a 3 B model on a GPU); low success is "
          f"expected here. Report: {args.out}/report.md, trials: {args.out}/eval/")
    return 0
