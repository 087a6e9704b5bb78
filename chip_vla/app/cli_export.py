"""Export a chip_vla dataset as LeRobot v2.1 + meta/modality.json (the layout Isaac-GR00T fine-tunes on)."""

from __future__ import annotations

import argparse
import sys

from chip_vla.data.errors import DataError

HELP = "export a chip_vla dataset as LeRobot v2.1 + meta/modality.json for Isaac-GR00T"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="chip_vla dataset folder")
    parser.add_argument("--out", required=True, help="output folder (must not exist)")
    parser.add_argument("--video-codec", choices=("h264", "copy"), default="h264",
                        help="re-encode videos as H.264, or copy the AV1 files")
    parser.add_argument("--crf", type=int, default=18, help="H.264 quality (lower is better)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.export import export_v21

    try:
        r = export_v21(args.root, args.out, video_codec=args.video_codec, crf=args.crf, overwrite=args.overwrite)
    except DataError as e:
        print(f"chip-vla export: {e}", file=sys.stderr)
        return 1
    print(f"{r.out}: {r.episodes} episodes, {r.frames} frames (LeRobot v2.1, {r.video_codec}) in {r.elapsed_s:.1f} s")
    return 0
