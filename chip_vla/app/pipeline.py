"""The whole pipeline on one task: collect demonstrations -> fine-tune -> evaluate autonomously -> report.

:func:`run_pipeline` is what ``make demo`` (``chip-vla demo``) runs on its embedded default and what
``scripts/full_scale.py`` runs at scale. Each stage is resumable and skipped when its output is
complete (an interrupted run continues where it stopped):

1. ``collect``: ``demos`` successful expert demonstrations on seeds ``demo_seed, demo_seed + 1, …``
   (failed attempts dropped) -> ``OUT/data`` (LeRobot v3.0);
2. ``finetune``: the CPU preset model for ``train_steps`` -> ``OUT/run``;
3. ``eval``: ``eval_trials`` autonomous trials on seeds ``eval_seed, …`` (>= 1000: never demo seeds)
   with the 2-minute limit -> ``OUT/eval/eval_info.json`` (+ summary PNG, videos);
4. the per-phase compliance metric on the held-out demos, and ``OUT/report.md`` with the figures,
   wall time per stage, the assists that were on, and what the scale means.

With ``committed_checkpoint`` (``chip-vla demo`` passes the repository's ``checkpoints/<task>`` when it
exists), that policy is evaluated on the same trials -> ``OUT/eval_committed/``, and the report puts
the two side by side: what ten minutes of CPU produce next to what the pipeline produces at scale.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chip_vla.errors import ChipVlaError
from chip_vla.runtime.executor import ExecutorSpec

EVAL_SEED = 1000  # evaluation seeds start here; demonstrations use 0, 1, ...


@dataclass(frozen=True)
class PipelineConfig:
    """One pipeline run (defaults: the ``make demo`` scale, ~15–25 min on 2 cores)."""

    task: str = "hold_and_wipe"  # task id
    demos: int = 12  # successful demonstrations to record
    demo_seed: int = 0  # seed of the first demonstration attempt
    image_size: int = 96  # recorded head-camera images (H = W) [px]; the model's default input size
    train_steps: int = 400  # optimiser steps
    batch_size: int = 32  # samples per step
    model_overrides: dict | None = None  # ChipVLAConfig fields to change from the CPU preset
    eval_trials: int = 4  # autonomous trials
    eval_seed: int = EVAL_SEED  # seed of the first trial (>= 1000: never a demo seed)
    time_limit_s: float | None = None  # None: the task's (120 s)
    keep_failures: bool = False  # keep failed demonstrations too (smoke runs with short time limits)
    workers: int = 2  # sim worker processes for collect and eval
    # where collect / eval episodes run (chip_vla.runtime.executor.ExecutorSpec; None: a local pool of `workers`)
    executor: ExecutorSpec | None = None
    # fine-tune intra-op threads. 1: on a busy 2-core machine torch's 2 spinning threads made a step 3.2x slower
    # and burn 3.5x the CPU (bench/train.py, batch 32, load 7.4-8.6: 3.6 vs 11.6 s/step); 0 = one per core
    torch_threads: int = 1
    eval_runtime: str = "onnx"  # 'onnx' (cached export, ~2x faster chunks on a CPU) or 'torch'
    # a trained policy (run or checkpoint dir, e.g. checkpoints/<task>) evaluated on the same trials, for comparison
    committed_checkpoint: str | None = None
    video: bool = True  # one mp4 per evaluation trial
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("demos", "train_steps", "batch_size", "eval_trials", "workers", "image_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PipelineConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_seed < self.demo_seed + self.demos:
            raise ValueError(f"PipelineConfig.eval_seed {self.eval_seed} overlaps the demonstration seeds "
                             f"{self.demo_seed}..{self.demo_seed + self.demos - 1}; use seeds >= 1000")


class PipelineError(ChipVlaError, RuntimeError):
    """A stage could not produce what the next one needs (the message says which and why)."""


def _log(msg: str) -> None:
    print(f"[chip-vla demo] {msg}", flush=True)


def _collect(cfg: PipelineConfig, out: Path) -> dict[str, Any]:
    from chip_vla.data.meta import load_chip_meta
    from chip_vla.data.recorder import RecorderConfig, record_episodes
    from chip_vla.tasks import load_task
    from chip_vla.tasks.sim_source import TaskEpisodeSource

    task = load_task(cfg.task)
    root = out / "data"
    meta = load_chip_meta(root) if (root / "meta").exists() else None
    have = len(meta.episodes) if meta else 0
    next_attempt = meta.next_attempt if meta else 0
    if have >= cfg.demos:
        _log(f"collect: {root} already holds {have} demonstrations (skipped)")
        return {"skipped": True, "episodes": have}
    src = TaskEpisodeSource(task_id=task.id, image_size=(cfg.image_size, cfg.image_size), time_limit_s=cfg.time_limit_s)
    rcfg = RecorderConfig(task_id=task.id, instruction=task.instruction, image_size=(cfg.image_size,) * 2,
                          cameras=src.cameras(), keep_failures=cfg.keep_failures, seed=cfg.demo_seed,
                          # 3 attempts per demo at most, and demo seeds never reach the evaluation seeds
                          max_attempts=max(1, min(3 * cfg.demos, cfg.eval_seed - cfg.demo_seed - next_attempt)))
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.demos, initial=have, desc=f"collect {task.id}", unit="demo")

    def on_episode(spec, res, record) -> None:
        if bar is not None:
            bar.update(int(record is not None))
            bar.set_postfix_str(f"seed {spec.seed} {'ok' if res.success else res.info.get('failure_mode')}")

    try:
        ex = cfg.executor.make() if cfg.executor is not None else None
        s = record_episodes(src, root, cfg.demos, rcfg, resume=root.exists(), workers=ex.slots if ex else cfg.workers,
                            executor=ex, on_episode=on_episode)
    finally:
        if bar is not None:
            bar.close()
    if s.episodes < cfg.demos:
        raise PipelineError(f"collect: the expert succeeded in only {s.episodes} of {s.attempts} attempts on "
                            f"{task.id} (wanted {cfg.demos} demonstrations in {root}); a short time limit "
                            f"({cfg.time_limit_s} s) cuts episodes before success — raise it or keep failures")
    return {"skipped": False, "episodes": s.episodes, "attempts": s.attempts, "failed_attempts": s.failures_dropped,
            "frames": s.frames_written, "record_fps": round(s.record_fps, 1)}


def _finetune(cfg: PipelineConfig, out: Path) -> dict[str, Any]:
    from chip_vla.model import checkpoint as ck
    from chip_vla.model.configuration_chip_vla import RunConfig, cpu_preset
    from chip_vla.train.data_bridge import load_training_data
    from chip_vla.train.run_logs import read_csv
    from chip_vla.train.training import finetune

    run_dir = out / "run"
    log = run_dir / "train_log.csv"
    if log.exists():
        rows = read_csv(log)
        if rows and int(float(rows[-1]["step"])) >= cfg.train_steps:
            _log(f"finetune: {run_dir} already trained to step {rows[-1]['step']} (skipped)")
            return {"skipped": True, "steps": cfg.train_steps}
    model, train = cpu_preset()
    model = dataclasses.replace(model, image_size=cfg.image_size, **(cfg.model_overrides or {}))
    every = max(10, cfg.train_steps // 4 // 10 * 10)
    train = dataclasses.replace(train, steps=cfg.train_steps, batch_size=cfg.batch_size, save_every=every,
                                val_every=every, log_every=10, num_workers=0, device="cpu",
                                torch_threads=cfg.torch_threads)
    run_cfg = RunConfig(model=model, train=train)
    data = load_training_data([out / "data"], run_cfg.model, run_cfg.train)
    resume = (run_dir / ck.CONFIG_NAME).exists()
    r = finetune(run_dir, data, run_cfg, resume=resume, progress=cfg.progress)
    return {"skipped": False, "steps": r.step, "train_loss": r.train_loss, "val_loss": r.val_loss,
            "samples_per_s": round(r.samples_per_s, 1)}


def run_pipeline(cfg: PipelineConfig, out: str | Path) -> dict[str, Any]:
    """Run (or continue) the pipeline in ``out``; returns the report dict (also ``out/report.json``)."""
    from chip_vla.app.compliance_metric import compliance_by_phase, format_table
    from chip_vla.model.onnx_policy import load_any_policy
    from chip_vla.tasks import load_task
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = _finished_report(cfg, out)
    if done is not None:
        _log(f"{out / 'report.json'}: this pipeline already ran to the end (delete the file to evaluate again)")
        return done
    task = load_task(cfg.task)
    walls: dict[str, float] = {}
    t0 = time.perf_counter()
    _log(f"1/4 collect {cfg.demos} expert demonstrations of {task.id} ({cfg.image_size}px stereo, 20 Hz)")
    col = _collect(cfg, out)
    walls["collect_s"] = round(time.perf_counter() - t0, 1)
    t1 = time.perf_counter()
    _log(f"2/4 fine-tune the CPU-preset policy for {cfg.train_steps} steps (batch {cfg.batch_size})")
    ft = _finetune(cfg, out)
    walls["finetune_s"] = round(time.perf_counter() - t1, 1)
    t2 = time.perf_counter()
    _log(f"3/4 evaluate {cfg.eval_trials} autonomous trials (seeds {cfg.eval_seed}..) with the "
         f"{task.time_limit_s if cfg.time_limit_s is None else cfg.time_limit_s:.0f} s limit")
    policy = PolicySpec(kind="checkpoint", checkpoint=str(out / "run"), runtime=cfg.eval_runtime)
    info = run_eval(task, policy, trials=cfg.eval_trials,
                    seed=cfg.eval_seed, workers=cfg.workers, out_dir=out / "eval", video=cfg.video,
                    progress=cfg.progress, time_limit_s=cfg.time_limit_s, executor=cfg.executor)
    walls["eval_s"] = round(time.perf_counter() - t2, 1)
    committed = None
    if cfg.committed_checkpoint is not None:
        t = time.perf_counter()
        _log(f"3b evaluate the committed policy {cfg.committed_checkpoint} on the same {cfg.eval_trials} trials")
        ref = run_eval(task, PolicySpec(kind="checkpoint", checkpoint=str(cfg.committed_checkpoint),
                                        runtime=cfg.eval_runtime),
                       trials=cfg.eval_trials, seed=cfg.eval_seed, workers=cfg.workers, out_dir=out / "eval_committed",
                       video=cfg.video, progress=cfg.progress, time_limit_s=cfg.time_limit_s, executor=cfg.executor)
        walls["eval_committed_s"] = round(time.perf_counter() - t, 1)
        committed = {"checkpoint": str(cfg.committed_checkpoint), **_eval_summary(ref)}
    t3 = time.perf_counter()
    _log("4/4 compliance per phase: policy vs demonstrator on the held-out demonstrations")
    comp = compliance_by_phase(load_any_policy(out / "run"), [out / "data"])
    walls["compliance_metric_s"] = round(time.perf_counter() - t3, 1)
    walls["total_s"] = round(time.perf_counter() - t0, 1)
    report = {"task": task.id, "config": dataclasses.asdict(cfg), "collect": col, "finetune": ft,
              "eval": _eval_summary(info), "assists": info.assists, "compliance": comp, "wall": walls}
    if committed is not None:
        report["committed"] = committed
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "report.md").write_text(format_report(report, format_table(comp)))
    return report


def _eval_summary(info) -> dict[str, Any]:
    a = info.aggregated
    lat = [e.policy_latency_ms["p50"] for e in info.per_episode if e.policy_latency_ms]
    return {"pc_success": a.pc_success, "n_success": a.n_success, "n_episodes": a.n_episodes,
            "ci95": a.pc_success_ci95, "failure_modes": a.failure_modes,
            "policy_latency_ms_p50": float(sum(lat) / len(lat)) if lat else None}


# the fields that make two pipeline runs the same experiment (not: workers, progress, video, runtime)
_SAME_RUN = ("task", "demos", "demo_seed", "image_size", "train_steps", "batch_size", "model_overrides",
             "eval_trials", "eval_seed", "time_limit_s", "keep_failures", "committed_checkpoint")


def _finished_report(cfg: PipelineConfig, out: Path) -> dict[str, Any] | None:
    """The report of a run of the same experiment in ``out`` that reached the end, else None."""
    f = out / "report.json"
    if not f.exists():
        return None
    r = json.loads(f.read_text())
    now = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))  # tuples as the file has them: lists
    same = all(r.get("config", {}).get(k) == v for k, v in now.items() if k in _SAME_RUN)
    return r if same and r.get("eval", {}).get("n_episodes") == cfg.eval_trials else None


def _committed_line(r: dict[str, Any]) -> str:
    c = r.get("committed")
    if not c:
        return ""
    lo, hi = c["ci95"]
    return (f"* the committed policy `{c['checkpoint']}` on the same trials: **{c['n_success']}/{c['n_episodes']} = "
            f"{c['pc_success']:.0f} %** (Wilson 95 % [{lo:.0f}, {hi:.0f}] %), failures {c['failure_modes']}")


def format_report(r: dict[str, Any], comp_table: str) -> str:
    c, e = r["config"], r["eval"]
    lo, hi = e["ci95"]
    return "\n".join([
        f"# chip_vla pipeline — {r['task']}", "",
        f"* demonstrations: {r['collect']['episodes']} successful expert episodes (seeds from {c['demo_seed']}), "
        f"{c['image_size']} px stereo at 20 Hz",
        f"* fine-tune: {r['finetune']['steps']} steps, batch {c['batch_size']} (CPU preset model)",
        f"* evaluation: **{e['n_success']}/{e['n_episodes']} = {e['pc_success']:.0f} %** success "
        f"(Wilson 95 % [{lo:.0f}, {hi:.0f}] %), seeds from {c['eval_seed']}, failures {e['failure_modes']}",
        f"* policy latency p50 {e['policy_latency_ms_p50']:.1f} ms" if e["policy_latency_ms_p50"] else "",
        _committed_line(r),
        f"* assists: {r['assists']}",
        f"* wall time: {r['wall']}", "",
        "What this scale means: the paper fine-tuned a 3 B-parameter GR00T N1.5 on 200–400 teleoperated "
        f"episodes per task on a GPU. This run uses {r['collect']['episodes']} scripted demonstrations and "
        f"{r['finetune']['steps']} CPU steps of a ~7 M-parameter model, so a low success rate is the expected "
        "outcome: the run shows the pipeline works end to end, not what the method reaches. "
        "See README 'Full-scale results' for the demos-vs-success curve.", "",
        comp_table, ""])
