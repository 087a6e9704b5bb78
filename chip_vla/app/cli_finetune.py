"""Fine-tune the chip_vla policy (flow-matching DiT) on one or more chip_vla datasets.

Examples::

    chip-vla finetune --dataset data/wipe --out runs/wipe --steps 5000 --batch-size 64
    chip-vla finetune --dataset data/wipe --out runs/wipe --steps 5000 --resume   # after a kill
    accelerate launch --num_processes 4 -m chip_vla.app.cli finetune --dataset data/wipe \\
        --out runs/wipe_gpu --preset gpu            # multi-GPU; --batch-size is per process
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

HELP = "Fine-tune the chip_vla policy on one or more datasets (checkpoints, logs, --resume)."


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", action="append", required=True, type=Path, metavar="DIR",
                   help="chip_vla dataset root (repeat for several)")
    p.add_argument("--out", required=True, type=Path, help="run directory, e.g. runs/NAME")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (default: from preset/config)")
    p.add_argument("--batch-size", type=int, default=None, help="samples per step and process")
    p.add_argument("--config", type=Path, default=None, help="YAML with optional preset, model, train sections")
    p.add_argument("--preset", choices=("cpu", "gpu"), default=None, help="size preset (when --config has none)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from checkpoints/last")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run in --out if chip_vla wrote it: the new run is trained beside it and swapped "
                        "in when finished (a kill keeps the old run); any other folder is refused untouched")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None)
    p.add_argument("--num-workers", type=int, default=None, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process (0: one per core)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="where the decoded-frame and frozen-encoder feature caches live (default $CHIP_VLA_CACHE)")
    p.add_argument("--rebuild-cache", action="store_true",
                   help="recompute the feature cache when it was made with another encoder / image size / "
                        "augmentation (it is refused otherwise)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def build_run_config(args: argparse.Namespace):
    """The RunConfig from --config/--preset, the saved run (with --resume) and the CLI overrides."""
    from chip_vla.model import checkpoint as ck
    from chip_vla.model.configuration_chip_vla import PRESETS, RunConfig, load_config_file

    saved = args.out / ck.CONFIG_NAME
    if args.resume and saved.exists():
        run = RunConfig.from_dict(ck.read_json(saved), str(saved))
    elif args.config is not None:
        model, train = load_config_file(args.config)
        run = RunConfig(model=model, train=train)
    else:
        model, train = PRESETS[args.preset or "cpu"]()
        run = RunConfig(model=model, train=train)
    over = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size), ("device", args.device),
                              ("num_workers", args.num_workers), ("torch_threads", args.threads)) if v is not None}
    from chip_vla.model.configuration_chip_vla import TrainConfig, config_from_dict

    train = config_from_dict(TrainConfig, over, "command line", base=run.train)
    return dataclasses.replace(run, train=train)


def _run_dir(args: argparse.Namespace):
    """Where the run is written: --out itself, or (--overwrite of a chip_vla run) a sibling swapped in at the end."""
    import contextlib

    from chip_vla.data.atomic import output_dir

    if args.resume or int(os.environ.get("WORLD_SIZE", "1")) > 1:  # resume in place; ranks share --out as is
        return contextlib.nullcontext(args.out)
    return output_dir(args.out, overwrite=args.overwrite, kind="run")


def run(args: argparse.Namespace) -> int:
    from chip_vla.errors import ChipVlaError
    from chip_vla.train.data_bridge import load_training_data
    from chip_vla.train.training import finetune

    if args.overwrite and (args.resume or int(os.environ.get("WORLD_SIZE", "1")) > 1):
        print("chip-vla finetune: --overwrite needs a single process and no --resume", file=sys.stderr)
        return 2
    try:
        run_cfg = build_run_config(args)
        data = load_training_data(args.dataset, run_cfg.model, run_cfg.train, cache_dir=args.cache_dir,
                                  rebuild_cache=getattr(args, "rebuild_cache", False), progress=not args.no_progress)
        with _run_dir(args) as where:
            result = finetune(where, data, run_cfg, resume=args.resume, progress=not args.no_progress)
        if Path(where) != Path(args.out):  # trained in the sibling that became --out
            result = dataclasses.replace(result, run_dir=Path(args.out),
                                         checkpoint=Path(args.out) / Path(result.checkpoint).relative_to(where))
    except ChipVlaError as e:
        print(f"chip-vla finetune: error: {e}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) == 0:  # one summary line under accelerate launch / torchrun
        print(json.dumps({k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(result).items()}))
    return 0
