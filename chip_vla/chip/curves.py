"""One figure with the learning curves of several runs: ``python -m chip_vla.chip.curves runs/chip out.png``.

``root/<mode>/curve.json`` are PPO runs (reward, 3-point error); ``root/distill_<mode>/curve.json`` are
distillation runs (:mod:`chip_vla.chip.distill`: action error against the Hooke teacher, 3-point error
and the probe grid's Hooke slope). ``--distill`` plots the latter.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

MODES = ("chip", "falcon", "noperturb")


def plot_run_curve(curve: list[dict], path: Path, title: str, panels: list[tuple[str, str, float, str]]) -> None:
    """One run's curve against env steps, one axis per panel ``(key, ylabel, scale, style)``; style ``"log"``
    plots on a log axis, ``"probe"`` only the points that have the key (with the Hooke slope 1 marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not curve:
        return
    fig, ax = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.2))
    for a, (key, label, scale, style) in zip(np.atleast_1d(ax), panels, strict=True):
        pts = [r for r in curve if key in r]
        x = np.array([r["env_steps"] for r in pts]) / 1e6
        y = [scale * r[key] for r in pts]
        if style == "log":
            a.semilogy(x, y)
        elif style == "probe":
            a.plot(x, y, "o-")
            a.axhline(1.0, color="k", lw=0.5)
        else:
            a.plot(x, y)
        a.set_xlabel("env steps [M]")
        a.set_ylabel(label)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_runs(root: str | Path, out: str | Path, smooth: int = 20) -> Path:
    """Reward and 3-point error against env steps for every ``root/<mode>/curve.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    k = np.ones(smooth) / smooth
    for mode in MODES:
        f = Path(root) / mode / "curve.json"
        if not f.exists():
            continue
        c = json.loads(f.read_text())
        x = np.array([r["env_steps"] for r in c])[smooth - 1:] / 1e6
        for a, key, scale in ((ax[0], "reward", 1.0), (ax[1], "point_err_m", 100.0)):
            a.plot(x, np.convolve([scale * r[key] for r in c], k, mode="valid"), label=mode)
    ax[0].set_ylabel("reward per step (x dt)")
    ax[1].set_ylabel("3-point error vs reference [cm]")
    for a in ax:
        a.set_xlabel("env steps [M]")
        a.legend()
    fig.suptitle(f"CHIP upper body, PPO on 2 shared CPU cores (moving average of {smooth} iterations)")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_distill_runs(root: str | Path, out: str | Path) -> Path:
    """Teacher-action error, 3-point error and probe slope against env steps for ``root/distill_<mode>``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    for mode in MODES:
        f = Path(root) / f"distill_{mode}" / "curve.json"
        if not f.exists():
            continue
        c = json.loads(f.read_text())
        x = np.array([r["env_steps"] for r in c]) / 1e6
        ax[0].semilogy(x, [r["fresh_mse"] for r in c], label=mode)
        ax[1].plot(x, [100 * r["point_err_m"] for r in c], label=mode)
        pr = [r for r in c if "probe_slope" in r]
        ax[2].plot([r["env_steps"] / 1e6 for r in pr], [r["probe_slope"] for r in pr], "o-", label=mode)
    ax[0].set_ylabel("student action MSE vs teacher (fresh data)")
    ax[1].set_ylabel("3-point error vs reference [cm]")
    ax[2].set_ylabel("Hooke slope, probe grid (1 = Hooke)")
    ax[2].axhline(1.0, color="k", lw=0.5)
    for a in ax:
        a.set_xlabel("env steps [M]")
        a.legend()
    fig.suptitle("CHIP upper body: DAgger from the Hooke oracle on 2 shared CPU cores")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", help="folder of run directories (runs/chip)")
    ap.add_argument("out", help="PNG to write")
    ap.add_argument("--distill", action="store_true", help="plot the distill_<mode> runs")
    a = ap.parse_args()
    print(plot_distill_runs(a.root, a.out) if a.distill else plot_runs(a.root, a.out))
