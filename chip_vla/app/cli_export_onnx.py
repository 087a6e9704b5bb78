"""Export a chip_vla checkpoint to ONNX (whole chunk: 4 Euler steps, noise as an input) and check parity.

Example::

    chip-vla export-onnx --checkpoint runs/wipe --out policy.onnx
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "Export a checkpoint to ONNX (+ sidecar JSON) and report the torch/ONNX max abs difference."


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, type=Path, help="run directory or checkpoint directory")
    p.add_argument("--out", required=True, type=Path, help="output .onnx path (sidecar: <out>.json)")


def run(args: argparse.Namespace) -> int:
    from chip_vla.model.errors import ModelError
    from chip_vla.model.onnx_policy import export_checkpoint

    try:
        report = export_checkpoint(args.checkpoint, args.out)
    except ModelError as e:
        print(f"chip-vla export-onnx: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(report))
    return 0
