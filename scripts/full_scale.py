"""Full-scale results (issue 6): demos-vs-success curves per task, 20 trials on seeds >= 1000, resumable.

For each task and each demo count N (ascending), the demonstrations are recorded once into
``OUT/<task>/data`` (growing: the N = 50 set is the N = 25 set plus 25 more), snapshotted into
``OUT/<task>/n<N>/data``, and :func:`chip_vla.app.pipeline.run_pipeline` fine-tunes and evaluates
there (each stage skipped when done, so rerunning the same command continues). At the end a markdown
table (``OUT/results.md``) and one JSON line with ``success_<task>_n<N>``; ``--ablations`` adds the
``box_lift`` policy with its compliance overridden to stiff (0, 0) and to the most compliant (0.05, 0.05).

Cost on this 2-core CPU (measured figures in README): recording runs at about real time per worker,
fine-tuning the CPU preset ~1 s/step at batch 64, an evaluation trial up to 120 s of sim time.

Usage: ``python scripts/full_scale.py --tasks box_lift,hold_and_wipe,wipe_whiteboard --demos 25,50,100
[--steps 3000] [--out runs/full] [--ablations] [--executor ray [--ray-address auto|HOST:PORT]]``.

``--executor ray``: the tasks' chains run concurrently (one driver thread per task), and their
collection and evaluation episodes go to one Ray cluster (started here, or ``--ray-address``);
fine-tuning stays a separate job per point, in the driver (docs/scale.md).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

PAPER = {"wipe_whiteboard": (60, 400), "hold_and_wipe": (80, 200), "box_lift": (90, 200)}  # % success, demos


def grow_demos(task: str, n: int, out: Path, workers: int, executor=None) -> Path:
    """The first ``n`` successful demos of ``task`` (recorded once, shared), snapshotted for this point."""
    from chip_vla.app.pipeline import PipelineConfig, _collect

    shared = out / task
    _collect(PipelineConfig(task=task, demos=n, workers=workers, executor=executor), shared)
    snap = out / task / f"n{n}" / "data"
    if not snap.exists():
        snap.parent.mkdir(parents=True, exist_ok=True)
        tmp = snap.with_name(".data.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(shared / "data", tmp)
        tmp.rename(snap)
    return snap.parent


def results_table(out: Path) -> list[str]:
    """The markdown table of every finished point under ``out`` (this run's and earlier runs')."""
    lines = ["| task | demos | steps | success | Wilson 95 % | paper (demos) | compliance MAE L/R [m/N] | "
             "ablations (stiff / most compliant) | assists | wall [s] fine-tune + eval |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    reports = sorted(out.glob("*/n*/report.json"), key=lambda f: (f.parent.parent.name, int(f.parent.name[1:])))
    for f in reports:
        r = json.loads(f.read_text())
        task, c, e, w, a = r["task"], r["config"], r["eval"], r["wall"], r["assists"]
        p, pn = PAPER.get(task, (None, None))
        mae = (r.get("compliance") or {}).get("overall_mae")
        mae_s = "-" if not mae else f"{mae[0]:.4f} / {mae[1]:.4f}"
        abl = []
        for name in ("stiff", "compliant"):
            info = f.parent / f"eval_{name}" / "eval_info.json"
            if info.exists():
                agg = json.loads(info.read_text())["aggregated"]
                abl.append(f"{agg['pc_success']:.0f} %")
        lo, hi = e.get("ci95", (None, None))
        ci = "-" if lo is None else f"[{lo:.0f}, {hi:.0f}]"
        lines.append(f"| {task} | {c['demos']} | {c['train_steps']} (batch {c['batch_size']}) | "
                     f"{e['n_success']}/{e['n_episodes']} ({e['pc_success']:.0f} %) | {ci} | {p} % ({pn}) | {mae_s} | "
                     f"{' / '.join(abl) or '-'} | base {a['base_assist']}, grasp weld {a['grasp_assist']} | "
                     f"{w.get('finetune_s', 0):.0f} + {w.get('eval_s', 0):.0f} |")
    return lines


def run_task(task: str, a: argparse.Namespace, out: Path, executor) -> dict:
    """Every demo count of one task (ascending), and its ablations; the figures of its finished points."""
    from chip_vla.app.pipeline import EVAL_SEED, PipelineConfig, run_pipeline

    figures = {}
    for n in sorted(int(x) for x in a.demos.split(",")):
        point = grow_demos(task, n, out, a.workers, executor)
        cfg = PipelineConfig(task=task, demos=n, train_steps=a.steps, batch_size=a.batch_size,
                             eval_trials=a.trials, eval_seed=EVAL_SEED, workers=a.workers, video=False,
                             executor=executor)
        r = run_pipeline(cfg, point)
        e = r["eval"]
        figures[f"success_{task}_n{n}"] = e["pc_success"]
        if a.ablations and task == "box_lift":
            from chip_vla.tasks import load_task
            from chip_vla.tasks.evaluate import run_eval
            from chip_vla.tasks.policy import PolicySpec

            for name, comp in (("stiff", (0.0, 0.0)), ("compliant", (0.05, 0.05))):
                if (point / f"eval_{name}" / "eval_info.json").exists():  # done by an earlier run
                    continue
                info = run_eval(load_task(task), PolicySpec(kind="checkpoint", checkpoint=str(point / "run"),
                                                            compliance=comp, runtime="onnx"),
                                trials=a.trials, seed=EVAL_SEED, workers=a.workers,
                                out_dir=point / f"eval_{name}", plot=False, executor=executor)
                figures[f"success_{task}_n{n}_{name}"] = info.aggregated.pc_success
    return figures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="box_lift,hold_and_wipe,wipe_whiteboard")
    ap.add_argument("--demos", default="25,50,100", help="demo counts, ascending")
    ap.add_argument("--steps", type=int, default=3000, help="fine-tune steps per point")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "runs" / "full"))
    ap.add_argument("--ablations", action="store_true", help="box_lift compliance overrides (stiff, most compliant)")
    ap.add_argument("--executor", choices=("local", "ray"), default="local",
                    help="ray: the tasks concurrently, collect/eval episodes on a Ray cluster (docs/scale.md)")
    ap.add_argument("--ray-address", default=None, help="with --executor ray: 'auto' or HEAD:PORT of a running cluster")
    a = ap.parse_args()
    from chip_vla.runtime.executor import ExecutorSpec

    out = Path(a.out)
    spec = None
    if a.executor == "ray":
        spec = ExecutorSpec(kind="ray", workers=a.workers, ray_address=a.ray_address)
        holder = spec.make()  # one cluster for every thread; the executors the stages make share it
    tasks = a.tasks.split(",")
    try:
        if spec is None:
            figures = {}
            for task in tasks:
                figures.update(run_task(task, a, out, None))
        else:
            import concurrent.futures as cf

            with cf.ThreadPoolExecutor(max_workers=len(tasks)) as pool:
                figures = {}
                for f in [pool.submit(run_task, task, a, out, spec) for task in tasks]:
                    figures.update(f.result())
    finally:
        if spec is not None:
            holder.close()
    lines = results_table(out)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
