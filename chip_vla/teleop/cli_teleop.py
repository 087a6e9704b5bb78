"""Teleoperate a task in sim by keyboard or a VR/ZMQ stream and record episodes (chip-vla teleop).

    chip-vla teleop --task box_lift --record runs/my_box            # keyboard, record episodes
    chip-vla teleop --task hold_and_wipe --stream tcp://127.0.0.1:5556  # + a SONIC planner stream
    chip-vla teleop --keys                                          # print the key map

See docs/teleop.md for the key map and the stream layout.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

HELP = "teleoperate a task in sim (keyboard in a terminal, or a SONIC-layout ZMQ stream) and record episodes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", help="task id (box_lift, hold_and_wipe, wipe_whiteboard)")
    p.add_argument("--record", type=Path, default=None, metavar="DIR",
                   help="record episodes into this LeRobot v3.0 dataset (new or empty folder, or --append)")
    p.add_argument("--append", action="store_true", help="add episodes to the dataset of the same task in DIR")
    p.add_argument("--seed", type=int, default=0, help="episode seeds are seed + attempt")
    p.add_argument("--image-size", type=int, default=128, help="recorded head-camera images are N x N px")
    p.add_argument("--no-preview", action="store_true", help="do not write the mp4 preview of each episode")
    p.add_argument("--preview-dir", type=Path, default=None, help="mp4 previews go here (default DIR.preview)")
    p.add_argument("--rrd", type=Path, default=None, help="also log the session to this rerun .rrd file")
    p.add_argument("--stream", default=None, metavar="ENDPOINT",
                   help="read SONIC planner messages from this ZMQ endpoint (e.g. tcp://127.0.0.1:5556)")
    p.add_argument("--stream-socket", choices=("sub", "pull"), default="sub",
                   help="sub: connect and subscribe to the 'planner' topic; pull: bind and pull")
    p.add_argument("--stream-secret-key", type=Path, default=None,
                   help="CURVE: this robot's NAME.key_secret (chip-vla keys); needed for a non-loopback --stream")
    p.add_argument("--stream-authorized-keys", type=Path, default=None,
                   help="CURVE: folder of the senders' public NAME.key files allowed to drive the robot")
    p.add_argument("--insecure", action="store_true",
                   help="accept a non-loopback --stream without CURVE (e.g. a VR app without keys); warns per "
                        "connection")
    p.add_argument("--no-keyboard", action="store_true", help="no keyboard (stream only; stop with Ctrl-C)")
    p.add_argument("--compliance-step", type=float, default=0.005, help="1/k change per key press [m/N]")
    p.add_argument("--pos-step", type=float, default=0.01, help="target translation per key press [m]")
    p.add_argument("--rot-step", type=float, default=5.0, help="target rotation per key press [deg]")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's episode time limit [s]")
    p.add_argument("--max-episodes", type=int, default=None, help="end the session after this many saved episodes")
    p.add_argument("--max-time", type=float, default=None, help="end the session after this much sim time [s]")
    p.add_argument("--fast", action="store_true", help="do not pace to real time (run as fast as the sim goes)")
    p.add_argument("--keys", action="store_true", help="print the key map and exit")


def run(args: argparse.Namespace) -> int:
    from chip_vla.teleop.errors import TeleopError
    from chip_vla.teleop.keymap import default_keymap

    if args.keys:
        print(default_keymap().describe())
        return 0
    if not args.task:
        print("chip-vla teleop: --task is required (box_lift, hold_and_wipe, wipe_whiteboard)", file=sys.stderr)
        return 2
    from chip_vla.data.errors import DataError
    from chip_vla.runtime.serving.auth import AuthConfig
    from chip_vla.tasks.errors import TaskError
    from chip_vla.teleop.operator import TeleopConfig
    from chip_vla.teleop.session import SessionConfig, TeleopSession
    from chip_vla.teleop.stream import StreamConfig

    try:
        cfg = SessionConfig(
            task_id=args.task, seed=args.seed, time_limit_s=args.time_limit, max_episodes=args.max_episodes,
            max_session_s=args.max_time, record_dir=args.record, append=args.append,
            image_size=(args.image_size, args.image_size), preview=not args.no_preview, preview_dir=args.preview_dir,
            rrd=args.rrd, realtime=not args.fast,
            teleop=TeleopConfig(pos_step_m=args.pos_step, rot_step_deg=args.rot_step,
                                compliance_step=args.compliance_step),
            stream=StreamConfig(endpoint=args.stream, socket=args.stream_socket,
                                auth=AuthConfig(secret_key=args.stream_secret_key,
                                                authorized_keys=args.stream_authorized_keys, insecure=args.insecure))
            if args.stream else None)
        if args.no_keyboard and cfg.stream is None:
            raise ValueError("--no-keyboard needs --stream ENDPOINT (nothing would drive the robot)")
        from chip_vla.teleop.keyboard import TerminalKeys

        keys = None if args.no_keyboard else TerminalKeys()  # fails early when stdin is no terminal
        session = TeleopSession(cfg, keys=keys)
        try:
            session.start()  # refuses a recording folder that holds another dataset before anything is written
        except BaseException:
            session.close()
            raise
        if keys is None:
            return _report(session.run())
        with keys:
            return _report(session.run())
    except (TeleopError, TaskError, DataError, ValueError) as e:
        print(f"chip-vla teleop: {e}", file=sys.stderr)
        return 2


def _report(summary) -> int:
    print(json.dumps(asdict(summary), indent=1))
    return 0
