"""Demos-vs-success curve of one task from finished evaluations, next to the paper's point.

Each point is an ``eval_info.json`` written by ``chip-vla eval`` (or ``scripts/full_scale.py``) for a
policy trained on N demonstrations; the plot shows its success with the Wilson 95 % interval and the
CHIP paper's real-robot result for the task (GR00T N1.5, Sec. V).

Usage::

    python scripts/demo_curve.py --task hold_and_wipe --out docs/curve_hold_and_wipe.png \\
        25=runs/i16_eval_hw25/eval_info.json 25=runs/bench_rollout_eval20/eval_info.json \\
        100=runs/i16_eval_hw100/eval_info.json 100=runs/i16_eval_hw100_seed1/eval_info.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# the paper's autonomous results (demos, success fraction), CHIP Sec. V
PAPER = {"hold_and_wipe": (200, 0.80), "box_lift": (200, 0.90), "wipe_whiteboard": (400, 0.60)}


def load_points(specs: list[str], task: str) -> list[tuple[int, dict]]:
    points = []
    for spec in specs:
        n, sep, path = spec.partition("=")
        if not sep or not n.isdigit():
            raise SystemExit(f"demo_curve: expected N=path/to/eval_info.json, got {spec!r}")
        info = json.loads(Path(path).read_text())
        if info.get("task") != task:
            raise SystemExit(f"demo_curve: {path} is an evaluation of {info.get('task')!r}, not {task!r}")
        if min(e["seed"] for e in info["per_episode"]) < 1000:
            raise SystemExit(f"demo_curve: {path} used seeds < 1000 (demonstration seeds); evaluate on seeds >= 1000")
        points.append((int(n), info["aggregated"]))
    return sorted(points, key=lambda p: p[0])


def plot(task: str, points: list[tuple[int, dict]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    n = [p[0] for p in points]
    s = [p[1]["pc_success"] / 100 for p in points]
    lo = [s[i] - p[1]["pc_success_ci95"][0] / 100 for i, p in enumerate(points)]
    hi = [p[1]["pc_success_ci95"][1] / 100 - s[i] for i, p in enumerate(points)]
    # several runs at one demo count (training seeds, copies): side by side, the line through their pooled rate
    rank = [sum(1 for m in n[:i] if m == n[i]) for i in range(len(n))]
    x = [v * 1.06 ** r for v, r in zip(n, rank, strict=True)]
    ax.errorbar(x, s, yerr=[lo, hi], marker="o", capsize=4, linestyle="none", color="tab:blue",
                label="chip_vla runs (sim, CPU, 7 M params)")
    ns = sorted(set(n))
    pooled = [sum(p[1]["n_success"] for p in points if p[0] == v) / sum(p[1]["n_episodes"] for p in points if p[0] == v)
              for v in ns]
    ax.plot(ns, pooled, color="tab:blue", alpha=0.5, label="pooled per demo count")
    for xx, y, p in zip(x, s, points, strict=True):
        ax.annotate(f"{p[1]['n_success']}/{p[1]['n_episodes']}", (xx, y), textcoords="offset points", xytext=(6, 4))
    if task in PAPER:
        pn, ps = PAPER[task]
        ax.plot([pn], [ps], marker="*", markersize=12, linestyle="none", color="tab:red",
                label="CHIP paper (real G1, GR00T N1.5)")
    ax.set_xscale("log")
    ax.set_xticks(sorted({*n, *([PAPER[task][0]] if task in PAPER else [])}))
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success (20 trials, Wilson 95 %)")
    ax.set_title(f"{task}: demonstrations vs success")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("points", nargs="+", help="N=eval_info.json (repeat N for several runs at one demo count)")
    a = ap.parse_args(argv)
    pts = load_points(a.points, a.task)
    plot(a.task, pts, Path(a.out))
    for n, agg in pts:
        print(f"{a.task} {n:>4} demos: {agg['n_success']}/{agg['n_episodes']} ({agg['pc_success']:.0f} %, "
              f"Wilson [{agg['pc_success_ci95'][0]:.0f}, {agg['pc_success_ci95'][1]:.0f}] %)")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
