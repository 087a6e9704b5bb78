"""``chip-vla compliance-demo``: push each wrist at several 1/k (library: :mod:`chip_vla.app.compliance_demo`)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from chip_vla.app.compliance_demo import AXES, DemoConfig, run_compliance_demo
from chip_vla.app.compliance_report import format_summary
from chip_vla.runtime.control.factory import ControllerChoice, ControllerChoiceError

__all__ = ["DemoConfig", "format_summary", "run_compliance_demo"]

HELP = "compliance demo: push each wrist at several 1/k; writes a Hooke plot, an mp4, a rerun .rrd, results.json"


# ----------------------------------------------------------------------------- CLI
def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    parser.add_argument("--out", default="outputs/demo", help="output folder")
    parser.add_argument("--hands", default=",".join(d.hands), help="hands to push: left,right")
    parser.add_argument("--compliances", type=_floats, default=d.compliances, help="1/k values [m/N], comma-separated")
    parser.add_argument("--forces", type=_floats, default=d.forces, help="force magnitudes [N], comma-separated")
    parser.add_argument("--axis", choices=sorted(AXES), default=d.axis, help="world axis of the push (±)")
    parser.add_argument("--video-pushes", type=int, default=d.video_pushes, help="pushes per hand in the mp4")
    parser.add_argument("--no-video", action="store_true", help="skip rendering (no mp4, no camera images)")
    parser.add_argument("--workers", type=int, default=d.workers, help="processes (at most one per hand)")
    parser.add_argument("--quick", action="store_true", help="fewer pushes (1/k 0, 0.02, 0.05; 5 and 20 N)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--controller", choices=("model", "learned"), default="model",
                        help="the controller pushed: model-based, or the learned hybrid (needs --controller-onnx)")
    parser.add_argument("--controller-onnx", default=None, help="with --controller learned: the policy file, e.g. "
                                                                  "bench/chip_policies/chip.onnx")
    parser.add_argument("--reference", default=None, metavar="RESULTS_JSON",
                        help="results.json of another run (e.g. the model-based controller's) to plot beside")


def run(args: argparse.Namespace) -> int:
    try:
        choice = ControllerChoice(args.controller, args.controller_onnx)
    except ControllerChoiceError as e:
        print(f"chip-vla compliance-demo: {e}", file=sys.stderr)
        return 2
    if args.reference is not None and not Path(args.reference).is_file():
        print(f"chip-vla compliance-demo: --reference {args.reference}: no such file (a results.json of an "
              f"earlier compliance-demo run)", file=sys.stderr)
        return 2
    cfg = DemoConfig(hands=tuple(h.strip() for h in args.hands.split(",") if h.strip()),
                     compliances=tuple(args.compliances), forces=tuple(args.forces), axis=args.axis,
                     video=not args.no_video, video_pushes=args.video_pushes, workers=args.workers,
                     controller=choice)
    if args.quick:
        cfg = replace(cfg, compliances=(0.0, 0.02, 0.05), forces=(2.0, 5.0, 20.0))
    s = run_compliance_demo(args.out, cfg, progress=not args.no_progress, reference=args.reference)
    print(format_summary(s))
    o = s["outputs"]
    print("outputs:")
    print(f"  plot     {o['plot']}")
    print(f"  video    {o['video'] or '(none)'}")
    print(f"  rerun    {o['rerun']}   (view: rerun {o['rerun']})")
    print(f"  results  {o['results']}")
    return 0
