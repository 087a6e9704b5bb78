"""Record demonstrations of a task in sim (scripted teleoperator by default) as a LeRobot v3.0 dataset.

``chip-vla collect --task box_lift --episodes 50 --out data/box_lift [--workers 2] [--keep-failures] [--resume]``

Episode ``i`` of attempt ``a`` uses seed ``--seed + a``; failed attempts are dropped (another seed
is tried) unless ``--keep-failures``. Every episode is committed on its own: Ctrl-C or a kill loses
at most the episodes in progress, and ``--resume`` continues the same dataset (same seeds
sequence). Library: :class:`chip_vla.tasks.sim_source.TaskEpisodeSource` +
:func:`chip_vla.data.recorder.record_episodes`.

``--executor ray [--ray-address auto|HOST:PORT]`` runs the episodes on a Ray cluster;
``--shards`` has each worker write its own shard, merged by LeRobot's aggregation
(:mod:`chip_vla.data.shards`, docs/scale.md).
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from chip_vla.runtime.executor import add_executor_arguments

HELP = "record task demonstrations in sim (scripted teleoperator) into a LeRobot v3.0 dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task id (a file chip_vla/tasks/specs/<id>.toml)")
    p.add_argument("--episodes", type=int, required=True, help="episodes the dataset should hold at the end")
    p.add_argument("--out", required=True, help="dataset folder (must not exist, unless --resume)")
    p.add_argument("--workers", type=int, default=1, help="sim worker processes (the main process encodes)")
    p.add_argument("--keep-failures", action="store_true",
                   help="keep failed episodes (flagged in episode_success); default: drop them and try the next seed")
    p.add_argument("--resume", action="store_true", help="continue an interrupted recording in --out")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out if chip_vla wrote it: the new dataset is recorded beside it and swapped in "
                        "when complete (a kill keeps the old one); any other folder is refused untouched")
    p.add_argument("--seed", type=int, default=0, help="seed of the first attempt (attempt a uses seed + a)")
    p.add_argument("--image-size", type=int, nargs=2, default=(128, 128), metavar=("H", "W"),
                   help="head-camera image size recorded [px]")
    p.add_argument("--policy", default="expert", help="'expert' or 'module:Factory' (any action source)")
    p.add_argument("--compliance", type=float, nargs=2, default=None, metavar=("LEFT", "RIGHT"),
                   help="expert only: fixed 1/k per hand [m/N] instead of the operator's phase-wise choice")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's time limit [s]")
    p.add_argument("--vcodec", default="hevc",
                   help="video codec: hevc (default: lossless planar RGB, the training frame is the recorded one) "
                        "or a lossy LeRobot codec at crf 30 (libsvtav1, h264: smaller files)")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="DART-style corrective data: execute the expert action + N(0, SIGMA^2) on the wrist "
                        "positions [m] and rotations [rad], record the clean expert action (flagged per episode "
                        "in meta/chip_vla.json as info.action_noise); default 0 (off)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_arguments(p)
    p.add_argument("--shards", action="store_true",
                   help="each worker writes its own LeRobot v3.0 shard under OUT.shards/ (storage every worker sees) "
                        "and the shards are merged into OUT with LeRobot's aggregation at the end (docs/scale.md); "
                        "default: frames travel to this process, which writes OUT")


def run(args: argparse.Namespace) -> int:
    from chip_vla.data.errors import DataError
    from chip_vla.data.recorder import RecorderConfig, record_episodes
    from chip_vla.runtime.executor import ExecutorError, ExecutorSpec
    from chip_vla.tasks import TaskError, load_task
    from chip_vla.tasks.sim_source import TaskEpisodeSource

    if args.episodes < 1 or args.workers < 1:
        print("chip-vla collect: --episodes and --workers must be >= 1", file=sys.stderr)
        return 2
    if args.overwrite and args.resume:
        print("chip-vla collect: --overwrite and --resume exclude each other (replace, or continue)", file=sys.stderr)
        return 2
    try:
        task = load_task(args.task)
        kind, target = ("expert", None) if args.policy == "expert" else ("import", args.policy)
        source = TaskEpisodeSource(task_id=task.id, image_size=tuple(args.image_size), policy_kind=kind,
                                   policy_target=target, compliance=tuple(args.compliance) if args.compliance else None,
                                   time_limit_s=args.time_limit, action_noise=args.action_noise)
        video = {} if args.vcodec == "hevc" else dict(vcodec=args.vcodec, pix_fmt="yuv420p", crf=30, preset=None,
                                                       extra_options={})
        cfg = RecorderConfig(task_id=task.id, instruction=task.instruction, image_size=tuple(args.image_size),
                             cameras=source.cameras(), keep_failures=args.keep_failures, seed=args.seed, **video)
        executor = None
        if args.executor == "ray" or args.workers > 1:  # sims in workers, this process encodes and writes
            executor = ExecutorSpec(kind=args.executor, workers=args.workers, ray_address=args.ray_address).make()
    except (TaskError, ValueError, ExecutorError) as e:
        print(f"chip-vla collect: {e}", file=sys.stderr)
        return 2
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"collect {task.id}", unit="ep", total=args.episodes)
    stats = {"ok": 0, "failed": 0}

    def on_episode(spec, res, record) -> None:
        stats["ok" if res.success else "failed"] += 1
        if bar is not None:
            if record is not None:
                bar.update(1)
            bar.set_postfix_str(f"seed {spec.seed}: {'ok' if res.success else res.info.get('failure_mode')} "
                                f"({stats['ok']} ok / {stats['failed']} failed)")

    from chip_vla.data.atomic import atomic_output_dir

    try:
        if args.shards:
            return _sharded(source, args, cfg, executor)
        with (atomic_output_dir(args.out, overwrite=True, kind="dataset") if args.overwrite
              else contextlib.nullcontext(args.out)) as where:
            s = record_episodes(source, where, args.episodes, cfg, resume=args.resume,
                                workers=executor.slots if executor else 1, executor=executor, on_episode=on_episode)
    except DataError as e:
        print(f"chip-vla collect: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if args.overwrite:
            print(f"\nchip-vla collect: interrupted; {args.out} is unchanged (the replacement was discarded)",
                  file=sys.stderr)
            return 130
        print(f"\nchip-vla collect: interrupted; the committed episodes in {args.out} are kept — "
              f"rerun with --resume to continue", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    print(f"{args.out}: {s.episodes} episodes ({s.written} written now, {s.attempts} attempts, "
          f"{s.failures_dropped} failed attempts dropped), {s.frames_written} frames in {s.elapsed_s:.0f} s "
          f"({s.record_fps:.0f} frames/s); assists: base {task.base_assist}, grasp weld "
          f"{'on' if task.grasp.assist else 'off'}")
    if s.episodes < args.episodes:
        print(f"chip-vla collect: only {s.episodes} of {args.episodes} episodes (the expert failed too often); "
              f"--keep-failures keeps failed ones", file=sys.stderr)
        return 1
    return 0


def _sharded(source, args: argparse.Namespace, cfg, executor) -> int:
    """``--shards``: per-worker shards on the executor, merged with LeRobot's aggregation."""
    from chip_vla.data.pool import ProcessPool
    from chip_vla.data.shards import record_sharded

    pool = executor if executor is not None else ProcessPool(1)
    r = record_sharded(source, args.out, args.episodes, cfg, pool, resume=args.resume,
                       on_shard=lambda d: print(f"shard {d['root']}: {d['episodes']} episodes "
                                                f"({d['written']} written now)", file=sys.stderr))
    print(f"{r['merged']}: {r['episodes']} episodes merged from {len(r['shards'])} shards (lerobot aggregate_datasets)")
    if r["episodes"] < args.episodes:
        print(f"chip-vla collect: only {r['episodes']} of {args.episodes} episodes (the expert failed too often); "
              f"--keep-failures keeps failed ones", file=sys.stderr)
        return 1
    return 0
