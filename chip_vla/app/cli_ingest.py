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
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.ingest import ingest

    try:
        r = ingest(args.src, args.out, args.mapping, image_size=args.image_size, task_id=args.task_id,
                   overwrite=args.overwrite)
    except DataError as e:
        print(f"chip-vla ingest: {e}", file=sys.stderr)
        return 1
    filled = f"; filled with neutral values: {', '.join(r.filled)}" if r.filled else ""
    print(f"{r.out}: {r.episodes} episodes, {r.frames} frames from {r.source_format} in {r.elapsed_s:.1f} s{filled}")
    return 0
