"""Write one episode as a rerun recording (.rrd): both cameras, 3-point targets, compliance and force plots."""

from __future__ import annotations

import argparse
import sys

from chip_vla.data.errors import DataError

HELP = "write one episode as an offline rerun recording (.rrd; open it with `rerun ep.rrd`)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="chip_vla dataset folder")
    parser.add_argument("--episode", type=int, default=0, help="episode index")
    parser.add_argument("--out", required=True, help="output .rrd file")
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.view import view_episode

    try:
        out = view_episode(args.root, args.episode, args.out, max_frames=args.max_frames)
    except DataError as e:
        print(f"chip-vla view: {e}", file=sys.stderr)
        return 1
    print(out)
    return 0
