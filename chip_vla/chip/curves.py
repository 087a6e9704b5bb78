"""One figure with the learning curves of several runs: ``python -m chip_vla.chip.curves runs/chip out.png``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

MODES = ("chip", "falcon", "noperturb")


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


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("root")
    ap.add_argument("out")
    a = ap.parse_args()
    print(plot_runs(a.root, a.out))
