"""Loopback robot: run the MuJoCo G1 as a "robot" on rt/lowcmd / rt/lowstate over DDS (default interface lo).

The library part is :func:`chip_vla.runtime.robot.sim_robot.start_sim_robot`; this is a few lines over
:class:`~chip_vla.runtime.robot.sim_robot.SimRobot`. Stop with Ctrl-C; a summary (commands received /
applied / rejected by reason, real-time factor, the assists that were on) is printed at the end.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

HELP = "run the MuJoCo G1 as a loopback robot over unitree_sdk2 DDS (rt/lowcmd in, rt/lowstate out)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--domain", type=int, default=0, help="DDS domain id")
    p.add_argument("--interface", default="lo", help="network interface ('auto': let cyclonedds choose)")
    p.add_argument("--assist", choices=("off", "walk", "hold"), default="hold",
                   help="base assist of the sim (the 'elastic band'); reported in the summary")
    p.add_argument("--duration", type=float, default=None, help="stop after this much simulated time [s]")
    p.add_argument("--no-realtime", action="store_true", help="step physics as fast as possible")
    p.add_argument("--mode-machine", type=int, default=5, help="robot type id reported in rt/lowstate")


def run(args: argparse.Namespace) -> int:
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.robot.sim_robot import SimRobot, SimRobotConfig

    cfg = SimRobotConfig(domain_id=args.domain, interface=None if args.interface == "auto" else args.interface,
                         assist=args.assist, realtime=not args.no_realtime, mode_machine=args.mode_machine)
    robot = SimRobot(build_model(), cfg)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"sim-robot: G1 on DDS domain {cfg.domain_id}, interface {cfg.interface!r}; assists {robot.assists}",
          flush=True)
    st = robot.run(stop, args.duration)
    print(json.dumps({"steps": st.steps, "sim_s": round(st.steps * robot.dt, 3), "wall_s": round(st.wall_s, 3),
                      "realtime_factor": round(st.realtime_factor, 3), "cmds_received": st.cmds_received,
                      "cmds_applied": st.cmds_applied, "cmds_rejected": st.cmds_rejected,
                      "last_reject": st.last_reject, "states_published": st.states_published,
                      "damped_steps": st.damped_steps, "assists": robot.assists}), flush=True)
    return 0
