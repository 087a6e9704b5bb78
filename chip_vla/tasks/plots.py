"""The PNG summary of an evaluation: success per seed, time to success, contact forces per hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chip_vla.tasks.results import EvalInfo


def plot_summary(info: EvalInfo, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = info.per_episode
    seeds = np.array([e.seed for e in eps])
    ok = np.array([e.success for e in eps])
    x = np.arange(len(eps))
    agg = info.aggregated
    fig, ax = plt.subplots(3, 1, figsize=(max(7.0, 0.35 * len(eps) + 3), 9), sharex=True)
    ax[0].bar(x, np.where(ok, 1.0, 0.0) + np.where(ok, 0.0, 0.05), color=np.where(ok, "tab:green", "tab:red"))
    for i, e in enumerate(eps):
        if not e.success:
            ax[0].text(i, 0.08, str(e.failure_mode), rotation=90, ha="center", va="bottom", fontsize=7)
    ax[0].set_ylabel("success")
    ax[0].set_ylim(0, 1.15)
    lo, hi = agg.pc_success_ci95
    ax[0].set_title(f"{info.task} — {info.policy}: {agg.pc_success:.0f} % success ({agg.n_success}/{agg.n_episodes}, "
                    f"Wilson 95 % [{lo:.0f}, {hi:.0f}] %), assists: base={info.assists.get('base_assist')}, "
                    f"grasp={info.assists.get('grasp_assist')}", fontsize=9)
    t = np.array([e.time_s for e in eps])
    ax[1].bar(x, np.where(ok, t, np.nan), color="tab:blue")
    ax[1].axhline(info.time_limit_s, color="k", lw=0.8, ls="--", label=f"limit {info.time_limit_s:.0f} s")
    ax[1].set_ylabel("time to success [s]")
    ax[1].legend(fontsize=8)
    peak = np.array([e.peak_contact_force_n for e in eps])
    mean = np.array([e.mean_contact_force_n for e in eps])
    w = 0.2
    for k, (name, c) in enumerate((("left", "tab:orange"), ("right", "tab:purple"))):
        ax[2].bar(x + (k - 0.5) * 2 * w - w / 2, mean[:, k], w, color=c, label=f"{name} mean")
        ax[2].bar(x + (k - 0.5) * 2 * w + w / 2, peak[:, k], w, color=c, alpha=0.4, label=f"{name} peak")
    ax[2].set_yscale("symlog", linthresh=10)
    ax[2].set_ylabel("hand contact force [N]")
    ax[2].legend(fontsize=7, ncol=4)
    ax[2].set_xticks(x, [str(s) for s in seeds], fontsize=7)
    ax[2].set_xlabel("seed")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
