"""Ingest a LeRobot v3.0 or v2.1(+modality.json) dataset as a chip_vla dataset through a mapping file."""

from __future__ import annotations

import argparse
import sys

from chip_vla.data.errors import DataError

HELP = "convert a LeRobot v3.0 / v2.1 (+modality.json) dataset into a chip_vla dataset (mapping file: docs/data.md)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="source dataset folder (never modified)")
    parser.add_argument("--mapping", default=None, help="YAML mapping file (omit for a source in CHIP layout)")
    parser.add_argument("--out", required=True, help="output folder (must not exist)")
    parser.add_argument("--image-size", type=int, default=None, help="resize images to N x N (default: keep)")
    parser.add_argument("--task-id", default="", help="task id stored per episode")
    parser.add_argument("--keep-fps", action="store_true",
                        help="write at the source's frame rate; by default a source above 20 fps is resampled to 20 Hz "
                             "and one below 20 fps is refused")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing output folder that chip_vla wrote (any other folder is refused)")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.ingest import ingest

    try:
        r = ingest(args.src, args.out, args.mapping, image_size=args.image_size, task_id=args.task_id,
                   overwrite=args.overwrite, keep_fps=args.keep_fps)
    except DataError as e:
        print(f"chip-vla ingest: {e}", file=sys.stderr)
        return 1
    filled = f"; filled with neutral values: {', '.join(r.filled)}" if r.filled else ""
    rate = f" resampled {r.source_fps} -> {r.fps} fps" if r.resampled else f" at {r.fps} fps"
    short = f"; 1-frame episodes (kept): {list(r.short_episodes)}" if r.short_episodes else ""
    print(f"{r.out}: {r.episodes} episodes, {r.frames} frames from {r.source_format}{rate} in {r.elapsed_s:.1f} s"
          f"{filled}{short}")
    return 0
