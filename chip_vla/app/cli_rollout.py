"""Run one autonomous trial of a policy on a task in sim: result, mp4 of both cameras + scene, rerun recording.

``chip-vla rollout --checkpoint runs/box --task box_lift --seed 1000 --video --rrd``

The trial is the evaluator's (:func:`chip_vla.tasks.evaluate.run_eval` with one trial): the same
success predicates, 120 s limit, ``eval_info.json``; ``--video`` writes
``OUT/videos/episode_000_seed_S.mp4`` and ``--rrd`` ``OUT/rrd/episode_000_seed_S.rrd`` (open with
``rerun FILE``). The policy is queried every ``--n-action-steps`` and its latency reported.

``--robot dds`` runs the same runner against a robot over unitree_sdk2 DDS (the G1, or
``chip-vla sim-robot`` on ``lo``; ``--start-sim-robot`` starts that loopback robot in this process):
``chip-vla rollout --robot dds --start-sim-robot --camera fake --checkpoint runs/box --task box_lift
--duration 10``. No success evaluator runs there; the summary reports the runner's and the DDS
backend's counters (:mod:`chip_vla.runtime.robot.robot_rollout`). Ctrl-C is an e-stop (damping).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from chip_vla.app import policy_args as pa

HELP = "run one autonomous trial of a policy (checkpoint, ONNX, server or expert) on a task: result, mp4, .rrd"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task id (a file chip_vla/tasks/specs/<id>.toml)")
    p.add_argument("--seed", type=int, default=1000, help="trial seed (demos use 0, 1, ...; evaluate on >= 1000)")
    p.add_argument("--out", default=None, help="output directory (default runs/rollout_<task>_seed<S>)")
    pa.add_trial_output_arguments(p)
    pa.add_policy_arguments(p)
    pa.add_controller_arguments(p)
    r = p.add_argument_group("robot (--robot dds)")
    r.add_argument("--robot", choices=("sim", "dds"), default="sim", help="sim: MuJoCo task episode; dds: a robot over DDS")
    r.add_argument("--domain", type=int, default=0, help="DDS domain id")
    r.add_argument("--interface", default="lo", help="network interface to the robot ('lo' for the loopback robot)")
    r.add_argument("--camera", default="fake", help="fake | opencv:DEVICE | tcp://host:port (ZMQ frame stream)")
    r.add_argument("--camera-secret-key", type=Path, default=None,
                   help="CURVE: this runner's NAME.key_secret for a camera stream on another machine")
    r.add_argument("--camera-server-key", type=Path, default=None, help="CURVE: the camera publisher's NAME.key")
    r.add_argument("--duration", type=float, default=20.0, help="rollout length on the robot [s]")
    r.add_argument("--dry-run", action="store_true", help="print the LowCmd stream instead of publishing it")
    r.add_argument("--start-sim-robot", action="store_true", help="start `chip-vla sim-robot` in this process (on lo)")


def run_dds(args: argparse.Namespace) -> int:
    import json

    from chip_vla.model.errors import ModelError
    from chip_vla.runtime.control.controller import ModelBasedController
    from chip_vla.runtime.control.motor_limits import MotorLimits
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.robot.cameras import CameraError
    from chip_vla.runtime.robot.control_loop import estop_on_signals
    from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotConfig
    from chip_vla.runtime.robot.robot_rollout import RobotSession, open_camera, run_robot_rollout
    from chip_vla.runtime.rollout import RolloutError, check_schema
    from chip_vla.tasks import TaskError, load_task
    from chip_vla.tasks.policy import make_learned

    try:
        task = load_task(args.task)
        spec = pa.policy_spec_from_args(args)
        if spec.kind not in ("checkpoint", "server"):
            raise ValueError("--robot dds needs a learned policy (--checkpoint or --policy-server); the expert is "
                             "privileged (sim state) and cannot run on a robot")
        runner = make_learned(spec, asynchronous=True)
        check_schema(runner.schema, task.instruction, task.id, runner.name, spec.allow_unseen_task)
        from chip_vla.runtime.serving.auth import AuthConfig

        camera = open_camera(args.camera, auth=AuthConfig(secret_key=args.camera_secret_key,
                                                          server_key=args.camera_server_key, insecure=args.insecure))
    except (TaskError, ValueError, RolloutError, ModelError, CameraError) as e:
        print(f"chip-vla rollout: {e}", file=sys.stderr)
        return 2
    g1 = build_model()
    handle = None
    if args.start_sim_robot:
        from chip_vla.runtime.robot.sim_robot import SimRobotConfig, start_sim_robot

        # its own process, as a real robot: its physics shares no interpreter lock with the command thread
        handle = start_sim_robot(SimRobotConfig(domain_id=args.domain, interface=args.interface), process=True)
        print(f"started the loopback robot (pid {handle.process.pid}) on DDS domain {args.domain} "
              f"({args.interface}); assists {handle.assists}")
    robot = DDSRobot(RobotConfig(domain_id=args.domain, interface=args.interface, dry_run=args.dry_run),
                     limits=MotorLimits.from_model(g1))
    # the session loads the compiled controller before the 500 Hz command thread starts (it would stall it)
    session = RobotSession(robot, ModelBasedController(g1), camera, task)
    robot.start()
    estop_on_signals(robot)
    try:
        res = run_robot_rollout(session, runner, args.duration, seed=args.seed, progress=not args.no_progress)
    finally:
        runner.close()
        robot.stop()
        camera.close()
        sim_stats = handle.stop() if handle is not None else None
    out = {"task": task.id, "policy": runner.name, **res.__dict__}
    if sim_stats is not None:
        out["sim_robot"] = {k: v for k, v in getattr(sim_stats, "__dict__", {}).items() if not k.startswith("_")}
    print(json.dumps(out, default=str))
    return 0 if not res.ended_by.startswith("error") else 1


def run(args: argparse.Namespace) -> int:
    from chip_vla.errors import ChipVlaError
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval

    if args.robot == "dds":
        return run_dds(args)
    out = args.out or f"runs/rollout_{args.task}_seed{args.seed}"
    try:
        task = load_task(args.task)
        policy = pa.policy_spec_from_args(args)
        info = run_eval(task, policy, trials=1, seed=args.seed, workers=1, out_dir=out, video=args.video,
                        progress=not args.no_progress, time_limit_s=args.time_limit, rrd=args.rrd, plot=False,
                        controller=pa.controller_choice_from_args(args))
    except (ChipVlaError, ValueError) as e:
        print(f"chip-vla rollout: {e}", file=sys.stderr)
        return 2
    ep = info.per_episode[0]
    verdict = "SUCCESS" if ep.success else f"FAILED ({ep.failure_mode}{': ' + ep.reason if ep.reason else ''})"
    print(f"{task.id} seed {ep.seed} / {info.policy}: {verdict} at t={ep.time_s:.1f} s (progress {ep.max_reward:.2f}), "
          f"peak contact force L/R {ep.peak_contact_force_n[0]:.1f}/{ep.peak_contact_force_n[1]:.1f} N, "
          f"wall {ep.wall_s:.1f} s, controller {info.controller['backend']}, assists {info.assists}")
    if ep.policy:
        lat = ep.policy_latency_ms or {}
        print(f"policy: {ep.policy['queries']} queries, latency p50 {lat.get('p50', float('nan')):.1f} ms "
              f"p95 {lat.get('p95', float('nan')):.1f} ms, {ep.policy['n_errors']} failed/rejected predictions")
    for what in (ep.video, ep.rrd):
        if what:
            print(f"wrote {what}")
    print(f"wrote {out}/eval_info.json")
    return 0
