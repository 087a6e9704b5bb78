"""Summarise a dataset: episodes, frames, fps, cameras, features, tasks, stats, demo success rate."""

from __future__ import annotations

import argparse
import json
import sys

from chip_vla.data.errors import DataError

HELP = "summarise a LeRobot dataset (v3.0 or v2.1): episodes, cameras, features, tasks, stats, success rate"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="dataset folder")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--no-stats", action="store_true", help="skip reading the data for per-field statistics")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.summary import format_summary, summarize

    try:
        s = summarize(args.root, with_stats=not args.no_stats)
    except DataError as e:
        print(f"chip-vla inspect: {e}", file=sys.stderr)
        return 1
    print(json.dumps(s.to_dict()) if args.json else format_summary(s))
    return 0
