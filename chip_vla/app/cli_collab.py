"""Two compliant G1s grasp, lift (and carry) a large object together: seeded trials -> eval_info.json, PNG, mp4s."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from chip_vla.errors import ChipVlaError

HELP = ("two-robot compliant grasp (paper Tab. II): the grasp planner, global 3-point tracking, seeded trials; "
        "success = lifted >= 10 cm and held 5 s (with --transport: carried and placed)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from chip_vla.tasks.collab.objects import OBJECTS

    parser.add_argument("--object", choices=sorted(OBJECTS), default="box35",
                        help="box18/box35: box 18/35 cm high (0.50 x 0.40 m footprint); sphere12/35: radius 12/35 cm")
    parser.add_argument("--compliance", type=float, default=0.04,
                        help="1/k of all four hands [m/N]; 0 = always stiff (the controller's bounded stiffest mode)")
    parser.add_argument("--trials", type=int, default=20, help="number of trials (seed, seed+1, ...)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the first trial (>= 1000: evaluation range)")
    parser.add_argument("--out", required=True, help="output folder (eval_info.json, summary.png, videos/)")
    parser.add_argument("--video", action="store_true", help="one mp4 per trial from the scene camera")
    parser.add_argument("--transport", type=float, default=0.0, metavar="M",
                        help="after the hold, carry the object M metres along world +y and place it (0: lift only)")
    parser.add_argument("--start-back", type=float, default=None, metavar="M",
                        help="robots start M metres behind their planned stance and walk in (default: the config's)")
    parser.add_argument("--isotropic", action="store_true",
                        help="isotropic wrist compliance (default: unidirectional along the palm axis)")
    parser.add_argument("--pose-noise", type=float, default=0.0, metavar="M",
                        help="white noise std of the root pose estimate [m] (yaw: M rad); reported")


def run(args: argparse.Namespace) -> int:
    from chip_vla.runtime.control.global_tracking import PoseNoiseConfig
    from chip_vla.tasks.collab.evaluate import run_collab_eval
    from chip_vla.tasks.collab.trial import CollabConfig

    if args.trials < 1:
        print("chip-vla collab: --trials must be >= 1", file=sys.stderr)
        return 2
    cfg = CollabConfig(object=args.object, compliance=args.compliance, unidirectional=not args.isotropic,
                       noise=PoseNoiseConfig(pos_noise_m=args.pose_noise, yaw_noise_rad=args.pose_noise))
    cfg = replace(cfg, script=replace(cfg.script, transport_m=args.transport))
    if args.start_back is not None:
        cfg = replace(cfg, start_back_m=args.start_back)
    try:
        info = run_collab_eval(cfg, args.trials, args.seed, args.out, video=args.video)
    except ChipVlaError as e:
        print(f"chip-vla collab: {e}", file=sys.stderr)
        return 1
    a = info.aggregated
    lo, hi = a.pc_success_ci95
    print(f"{args.object} at 1/k {args.compliance:g}: {a.pc_success:.0f} % ({a.n_success}/{a.n_episodes}, Wilson 95 % "
          f"[{lo:.0f}, {hi:.0f}] %), failures {a.failure_modes}; {args.out}/eval_info.json")
    return 0
