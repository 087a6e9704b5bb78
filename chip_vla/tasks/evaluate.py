"""Evaluation: seeded trials of a policy on a task, in parallel worker processes (one sim each).

Trial ``i`` uses seed ``seed + i``: the task layout, masses and start pose, and the expert's
variation all derive from it, and each trial builds a fresh model, so a trial's result does not
depend on which worker ran it or what ran before (``workers=2`` gives the results of
``workers=1``). A policy that raises, or returns a wrong-length or NaN action, fails its trial with
the reason (``failure_mode`` ``policy_error`` / ``bad_action`` / ``nan``); the evaluation goes on.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from chip_vla import layout, provenance
from chip_vla.constants import FPS
from chip_vla.runtime.control.factory import ControllerChoice
from chip_vla.runtime.executor import ExecutorSpec, run_all
from chip_vla.tasks.kind import get_kind
from chip_vla.tasks.policy import PolicySpec, make_policy
from chip_vla.tasks.results import Aggregated, EpisodeResult, EvalInfo
from chip_vla.tasks.spec import TaskSpec

VIDEO_FPS = 10.0  # frames per second of simulated time in the per-trial mp4


@dataclass(frozen=True)
class TrialConfig:
    task: TaskSpec
    policy: PolicySpec
    seed: int
    episode_ix: int
    video_path: str | None = None
    rrd_path: str | None = None  # rerun recording of the trial
    render: bool = False  # render the stereo pair each step even if the policy does not need it
    progress: bool = False
    time_limit_s: float | None = None  # override (tests: short episodes)
    controller: ControllerChoice = field(default_factory=ControllerChoice)  # the controller backend


def run_trial(cfg: TrialConfig) -> EpisodeResult:
    """One episode; never raises for policy or sim failures (they become the failure mode)."""
    import dataclasses

    from chip_vla.tasks.env import TaskEnv

    t0 = time.perf_counter()
    task = cfg.task if cfg.time_limit_s is None else dataclasses.replace(cfg.task, time_limit_s=cfg.time_limit_s)
    policy = make_policy(cfg.policy, task)
    env = TaskEnv(task, render=bool(policy.needs_images or cfg.render), controller=cfg.controller)
    obs = env.reset(cfg.seed)
    policy.reset(env, cfg.seed)
    writer, renderer = _video(cfg, env)
    rrd = _rrd(cfg)
    bar = _bar(cfg, task)
    rewards: list[float] = []
    mode, reason, success = None, None, False
    assist_s = 0.0
    try:
        while True:
            try:
                action = policy.select_action(obs)
            except Exception as e:  # noqa: BLE001 - a policy bug fails the trial, not the evaluation
                mode, reason = "policy_error", f"step {env.steps}: {type(e).__name__}: {e}"
                break
            if rrd is not None:
                _log_rrd(rrd, env, policy, obs, action)
            res = env.step(action)
            rewards.append(res.reward)
            assist_s += env.substeps * env.loop.control_dt * float(env.sim.assist_active)
            obs = res.obs
            if writer is not None and env.steps % max(1, int(round(FPS / VIDEO_FPS))) == 0:
                _write_frame(writer, renderer, env, policy, action)
            if bar is not None and env.steps % FPS == 0:
                bar.n = min(env.time_s, task.time_limit_s)
                bar.set_postfix_str(f"progress {res.reward:.2f}")
            if res.done:
                success, mode, reason = res.success, res.failure_mode, res.reason
                break
    finally:
        if rrd is not None:
            rrd.flush()
            rrd.disconnect()
        if writer is not None:
            writer.close()
        if renderer is not None:
            renderer.close()
        if bar is not None:
            bar.close()
        env.close()
    ink = env.ink
    return EpisodeResult(
        episode_ix=cfg.episode_ix, seed=cfg.seed, success=bool(success), sum_reward=float(np.sum(rewards)),
        max_reward=float(np.max(rewards)) if rewards else 0.0, time_s=round(env.time_s, 4),
        failure_mode=None if success else mode, reason=reason,
        peak_contact_force_n=tuple(float(v) for v in env.contact_peak),  # type: ignore[arg-type]
        mean_contact_force_n=tuple(float(v) for v in env.mean_contact()),  # type: ignore[arg-type]
        ink_total=ink.n_cells if ink else 0, ink_left=ink.n_left if ink else 0,
        ink_visibility=asdict(env.ink_visibility) if getattr(env, "ink_visibility", None) else None,
        grasp_events=tuple(asdict(e) for e in env.grasp.state.events), base_assist_active_s=round(assist_s, 3),
        layout=plain_layout(env.scene.layout_dict()), wall_s=round(time.perf_counter() - t0, 3), video=cfg.video_path,
        rrd=cfg.rrd_path, policy=getattr(policy, "stats", None), policy_latency_ms=getattr(policy, "latency", None))


def _rrd(cfg: TrialConfig):
    if not cfg.rrd_path:
        return None
    import rerun as rr

    from chip_vla.data.view import log_static_axes

    Path(cfg.rrd_path).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("chip_vla_rollout")
    rec.save(cfg.rrd_path)
    rec.log("episode", rr.TextDocument(f"# {cfg.task.id} seed {cfg.seed}\n\npolicy: {cfg.policy.name}",
                                       media_type="text/markdown"), static=True)
    log_static_axes(rec)
    return rec


def _log_rrd(rec, env, policy, obs, action) -> None:
    """One 20 Hz step: the observation's cameras (when rendered), targets vs measured, 1/k, forces."""
    from chip_vla.data.view import log_frame

    rec.set_time("frame", sequence=env.steps)
    rec.set_time("time", duration=env.time_s)
    images = obs.images
    if not images and getattr(policy, "last_query_step", -1) == env.steps:  # a runner rendered for this query
        images = policy.last_images
    assists = np.array([float(env.sim.assist_active), float(any(h is not None for h in env.grasp.state.held))])
    log_frame(rec, np.asarray(action, float), obs.state, images=images, contact_force=env.last_contact,
              assists=assists)


def plain_layout(d: dict) -> dict:
    """The seeded layout with nested lists (ink strokes, cells) summarised as "N items" (JSON-friendly)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (tuple, list)) and v and isinstance(v[0], (tuple, list)):
            out[k] = f"{len(v)} items"
        else:
            out[k] = v
    return out


def _bar(cfg: TrialConfig, task: TaskSpec):
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=task.time_limit_s, desc=f"{task.id} ep {cfg.episode_ix} seed {cfg.seed}", unit="sim-s",
                leave=False, position=1 + cfg.episode_ix % max(1, int(os.environ.get("CHIP_VLA_EVAL_WORKERS", "1"))),
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} {unit} {postfix}")


def _video(cfg: TrialConfig, env):
    if not cfg.video_path:
        return None, None
    from chip_vla.runtime.sim.render import Mp4Writer, StereoRenderer

    return Mp4Writer(cfg.video_path, fps=VIDEO_FPS), StereoRenderer(env.g1)


def _write_frame(writer, renderer, env, policy, action) -> None:
    from chip_vla.runtime.sim.render import compose_frame

    left, right = renderer.stereo(env.d)
    a = np.asarray(action, float).reshape(-1)
    c = a[layout.ACTION_COMPLIANCE] if a.size == layout.ACTION_DIM else None
    comp = f"1/k L {c[0]:.3f} R {c[1]:.3f}" if c is not None else ""
    phase = getattr(policy, "phase", "")
    caption = f"{env.spec.id}  t={env.time_s:5.1f}s  {phase}\n{comp}  F L {env.last_contact[0]:.1f} R {env.last_contact[1]:.1f} N"
    writer.write(compose_frame(renderer.scene(env.d), left, right, caption))


def _trial_safe(cfg: TrialConfig) -> EpisodeResult:
    try:
        return run_trial(cfg)
    except Exception as e:  # noqa: BLE001 - a crash (scene build, renderer) fails this trial only
        return EpisodeResult(episode_ix=cfg.episode_ix, seed=cfg.seed, success=False, sum_reward=0.0, max_reward=0.0,
                             time_s=0.0, failure_mode="error", reason=f"{type(e).__name__}: {e}\n"
                             f"{traceback.format_exc(limit=4)}", peak_contact_force_n=(0.0, 0.0),
                             mean_contact_force_n=(0.0, 0.0))


def preflight(policy: PolicySpec, task: TaskSpec) -> None:
    """Fail before the first trial if a learned policy cannot run ``task`` (layout, cameras, instruction).

    Raises :class:`chip_vla.runtime.rollout.RolloutError` (or the checkpoint's own load error).
    """
    if policy.kind not in ("checkpoint", "server"):
        return
    from chip_vla.runtime.rollout import check_schema, open_source

    source, schema, name = open_source(policy.checkpoint if policy.kind == "checkpoint" else None,
                                       policy.server if policy.kind == "server" else None, policy.device,
                                       policy.timeout_s, policy.auth)
    try:
        check_schema(schema, task.instruction, task.id, name, policy.allow_unseen_task)
    finally:
        if hasattr(source, "close"):
            source.close()


def eval_provenance(policy: PolicySpec, assists: dict) -> dict:
    """What made this evaluation: git, pins, assists, and the checkpoint's own provenance (its datasets)."""
    ckpt_prov = None
    if policy.kind == "checkpoint" and policy.checkpoint:
        p = Path(policy.checkpoint)
        for d in (p, p / "checkpoints" / "last", p.parent, p.parent.parent):
            f = d / "provenance.json"
            if f.is_file():
                try:
                    ckpt_prov = json.loads(f.read_text(encoding="utf-8"))
                except (OSError, ValueError):
                    ckpt_prov = {"unreadable": str(f)}
                break
    return provenance.record(assists=assists, policy=policy.name, checkpoint=policy.checkpoint,
                             server=policy.server, checkpoint_provenance=ckpt_prov)


def run_eval(task: TaskSpec, policy: PolicySpec, trials: int = 20, seed: int = 0, workers: int = 1,
             out_dir: str | Path | None = None, video: bool = False, progress: bool = False,
             time_limit_s: float | None = None, plot: bool = True, rrd: bool = False,
             executor: ExecutorSpec | None = None, controller: ControllerChoice | None = None) -> EvalInfo:
    """Run ``trials`` seeded episodes; writes ``eval_info.json`` (+ summary PNG, videos) to ``out_dir``.

    ``executor``: where the trials run (default: a local pool of ``workers``); a trial whose worker
    died is retried, then recorded as ``worker_lost`` (``eval_info.json["execution"]``).
    """
    t0 = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    policy = policy.resolved()
    preflight(policy, task)
    cfgs = [TrialConfig(task=task, policy=policy, seed=seed + i, episode_ix=i, progress=progress,
                        video_path=str(out / "videos" / f"episode_{i:03d}_seed_{seed + i}.mp4") if video and out else None,
                        rrd_path=str(out / "rrd" / f"episode_{i:03d}_seed_{seed + i}.rrd") if rrd and out else None,
                        time_limit_s=time_limit_s, controller=controller or ControllerChoice()) for i in range(trials)]
    results, execution = _map(cfgs, workers, progress, executor)
    eps = sorted(results, key=lambda e: e.episode_ix)
    limit = time_limit_s if time_limit_s is not None else task.time_limit_s
    info = EvalInfo(task=task.id, instruction=task.instruction, policy=policy.name, seed=seed, time_limit_s=limit,
                    assists={"base_assist": task.base_assist, "base_assist_timeconst_s": task.base_assist_timeconst_s,
                             "grasp_assist": task.grasp.assist, "grasp_break_force_n": task.grasp.break_force_n,
                             "objects_in_hand_at_reset": get_kind(task.kind).objects_in_hand_at_reset},
                    controller={"backend": (controller or ControllerChoice()).name, **asdict(task.controller)},
                    per_episode=tuple(eps),
                    aggregated=Aggregated.of(eps, round(time.perf_counter() - t0, 3)), execution=execution)
    info = replace(info, provenance=eval_provenance(policy, info.assists))
    if out is not None:
        info.write(out / "eval_info.json")
        if plot:
            from chip_vla.tasks.plots import plot_summary

            plot_summary(info, out / "eval_summary.png")
    return info


def _map(cfgs: list[TrialConfig], workers: int, progress: bool,
         executor: ExecutorSpec | None = None) -> tuple[list[EpisodeResult], dict]:
    """Run the trials (in this process when one local worker suffices); returns them and the execution record."""
    spec = executor or ExecutorSpec(kind="local", workers=workers)
    in_process = spec.kind == "local" and (spec.workers <= 1 or len(cfgs) <= 1)
    ex = None if in_process else spec.make()  # before the bar: a cluster that is not there is one clean error
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cfgs), desc=f"trials ({spec.kind})", unit="trial", position=0)
    out: list[EpisodeResult] = []
    execution = {"executor": spec.kind, "workers": spec.workers, "ray_address": spec.ray_address,
                 "retries": 0, "attempts": {}, "worker_lost": []}
    if ex is None:
        for c in cfgs:
            out.append(_trial_safe(c))
            if bar is not None:
                bar.update(1)
    else:
        os.environ["CHIP_VLA_EVAL_WORKERS"] = str(workers)
        t_submit = time.perf_counter()
        try:
            for o in run_all(ex, _trial_safe, ((c.episode_ix, c) for c in cfgs)):
                c = cfgs[o.key]
                if o.attempts > 1:
                    execution["attempts"][str(c.episode_ix)] = o.attempts
                out.append(_lost(c, o) if o.lost else o.value)
                if o.lost:
                    execution["worker_lost"].append(c.episode_ix)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"retries {ex.retries}")
            execution["run_s"] = round(time.perf_counter() - t_submit, 3)  # first submit to last result
            execution["retries"] = ex.retries
            execution["slots"] = ex.slots
            execution["init_s"] = round(getattr(ex, "init_s", 0.0), 3)  # ray.init (0 for the local pool)
        finally:
            ex.close()
    if bar is not None:
        bar.close()
    return out, execution


def _lost(cfg: TrialConfig, o) -> EpisodeResult:
    """The record of a trial whose worker died on every attempt."""
    return EpisodeResult(episode_ix=cfg.episode_ix, seed=cfg.seed, success=False, sum_reward=0.0, max_reward=0.0,
                         time_s=0.0, failure_mode="worker_lost", reason=f"{o.attempts} attempts: {o.reason}",
                         peak_contact_force_n=(0.0, 0.0), mean_contact_force_n=(0.0, 0.0))
