"""Reports of the compliance demo: the Hooke plot, the mp4 of the pushes, the rerun recording, the text summary."""


from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from chip_vla.app.compliance_demo import DemoConfig


def plot_hooke(points: list[dict], cfg: DemoConfig, path: Path,
               reference: tuple[list[dict], str] | None = None) -> Path:
    """Displacement vs force along the push axis, per hand, with the ideal (1/k) f lines.

    reference: (points, controller name) of another run, drawn as crosses in the same colours.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hands = [h for h in cfg.hands if any(p["hand"] == h for p in points)]
    fig, axs = plt.subplots(1, len(hands), figsize=(6.2 * len(hands), 4.8), squeeze=False, sharey=True)
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(cfg.compliances))))
    fmax = max(cfg.forces)
    for ax, hand in zip(axs[0], hands, strict=True):
        for col, c in zip(colors, cfg.compliances, strict=True):
            lim = fmax if c == 0 else min(fmax, cfg.max_pred_disp / c)
            fl = np.linspace(-lim, lim, 3)
            ax.plot(fl, 100 * c * fl, "-", color=col, lw=1.2, alpha=0.8, label=f"ideal 1/k = {c:g} m/N")
            ps = [p for p in points if p["hand"] == hand and p["compliance"] == c]
            ok = [p for p in ps if not p["excluded"]]
            ex = [p for p in ps if p["excluded"]]
            ax.plot([p["force_nominal"] for p in ok], [100 * p["disp_along_signed"] for p in ok], "o", color=col,
                    ms=6, mec="k", mew=0.5)
            if ex:
                ax.plot([p["force_nominal"] for p in ex], [100 * p["disp_along_signed"] for p in ex], "o", mfc="none",
                        mec=col, ms=8, label=f"excluded (1/k = {c:g})")
            if reference is not None:
                rp = [p for p in reference[0] if p["hand"] == hand and p["compliance"] == c and not p["excluded"]]
                ax.plot([p["force_nominal"] for p in rp], [100 * p["disp_along_signed"] for p in rp], "x", color=col,
                        ms=7, mew=1.5, label=f"{reference[1]} (1/k = {c:g})" if c == cfg.compliances[0] else None)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.axvline(0, color="0.6", lw=0.6)
        ax.set_xlabel(f"force along world {cfg.axis} [N] (applied at the wrist site)")
        ax.set_title(f"{hand} wrist")
        ax.grid(alpha=0.3)
    axs[0][0].set_ylabel("steady displacement along the force (root frame) [cm]")
    axs[0][-1].legend(fontsize=8, loc="upper left")
    who = cfg.controller.name
    vs = f"; crosses: {reference[1]}" if reference is not None else ""
    fig.suptitle(f"Hooke's law at the wrist ({who} controller): measured (dots) vs (1/k) f (lines){vs}; base assist "
                 f"'{cfg.assist}' (pelvis held)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def concat_videos(segments: list[str], path: Path, fps: float) -> int:
    """Decode the per-hand segments and re-encode them into one mp4; returns the frame count."""
    import av

    from chip_vla.runtime.sim.render import Mp4Writer

    n = 0
    with Mp4Writer(path, fps) as w:
        for seg in segments:
            with av.open(seg) as cont:
                for fr in cont.decode(video=0):
                    w.write(fr.to_ndarray(format="rgb24"))
                    n += 1
    return n


def write_rerun(path: Path, results: list[dict], cfg: DemoConfig, summary: dict, png: Path | None) -> Path:
    """Time series per hand (wrist positions, forces, 1/k), the measured points and a few images."""
    import rerun as rr

    rec = rr.RecordingStream("chip_vla_compliance_demo")
    rec.save(str(path))
    rec.log("/info", rr.TextDocument(json.dumps({k: summary[k] for k in ("assists", "config", "per_compliance")},
                                                indent=1, default=str), media_type="text/plain"), static=True)
    if png is not None and png.exists():
        rec.log("/plot/hooke", rr.EncodedImage(path=str(png)), static=True)
    for res in results:
        hand = res["hand"]
        s = res["series"]
        if len(s["t"]) == 0:
            continue
        times = [rr.TimeColumn("sim_time", duration=s["t"])]
        hi = ("left", "right").index(hand)
        for a, name in enumerate("xyz"):
            for who, k in (("pushed", hi), ("other", 1 - hi)):
                rec.send_columns(f"/{hand}/wrist_pos_root/{who}/{name}", indexes=times,
                                 columns=rr.Scalars.columns(scalars=s["wrist_pos"][:, k, a]))
            rec.send_columns(f"/{hand}/target_pos_root/{name}", indexes=times,
                             columns=rr.Scalars.columns(scalars=s["target"][:, hi, a]))
            rec.send_columns(f"/{hand}/force_world/{name}", indexes=times,
                             columns=rr.Scalars.columns(scalars=s["force"][:, hi, a]))
        rec.send_columns(f"/{hand}/compliance_1_over_k", indexes=times,
                         columns=rr.Scalars.columns(scalars=s["compliance"][:, hi]))
        for p in res["points"]:
            rec.set_time("sim_time", duration=p["t_end"])
            rec.log(f"/{hand}/hooke/disp_along_force", rr.Scalars([p["disp_along_signed"]]))
            rec.log(f"/{hand}/hooke/predicted_along_force", rr.Scalars([p["compliance"] * p["force_nominal"]]))
        for smp in res["samples"]:
            rec.set_time("sim_time", duration=smp["t"])
            rec.log(f"/{hand}/camera/scene", rr.Image(smp["scene"]))
            rec.log(f"/{hand}/camera/left", rr.Image(smp["left"]))
            rec.log(f"/{hand}/camera/right", rr.Image(smp["right"]))
    rec.flush()
    rec.disconnect()
    return path


# ----------------------------------------------------------------------------- the demo
def format_summary(s: dict) -> str:
    """A short, honest text summary of :func:`run_compliance_demo`'s result."""
    lines = [f"Hooke's law at the wrists (base assist '{s['assists']['base_assist']}': pelvis held; "
             f"dt {s['timestep_s'] * 1e3:.1f} ms physics, {s['control_dt_s'] * 1e3:.0f} ms control)"]
    lines.append(f"  {'hand':5s} {'1/k':>6s} {'fit 1/k':>8s} {'fit err':>8s} {'max pt err':>10s} "
                 f"{'max |d|':>8s} {'|f|max':>6s} {'n':>3s} {'sat':>4s}")
    for r in s["per_compliance"]:
        fit = "-" if r["fit_compliance"] is None else f"{r['fit_compliance']:.4f}"
        fe = "-" if r["fit_rel_err"] is None else f"{100 * r['fit_rel_err']:.1f} %"
        pe = "-" if r["max_point_rel_err"] is None else f"{100 * r['max_point_rel_err']:.1f} %"
        lines.append(f"  {r['hand']:5s} {r['compliance']:6.3f} {fit:>8s} {fe:>8s} {pe:>10s} "
                     f"{100 * r['max_abs_disp_m']:6.2f}cm {r['max_force_n']:6.1f} {r['n_points']:3d} "
                     f"{r['saturated_steps']:4d}")
    mr = s["max_rel_err"]
    verdict = []
    if mr is not None:
        verdict.append(f"max point error {100 * mr:.1f} % of (1/k)f ({'within' if mr <= 0.15 else 'OUTSIDE'} "
                       f"the 15 % target)")
    if s["stiff_max_disp_m"] is not None:
        sd = s["stiff_max_disp_m"]
        verdict.append(f"stiff (1/k = 0) max displacement {100 * sd:.2f} cm "
                       f"({'within' if sd <= 0.01 else 'OUTSIDE'} the 1 cm target)")
    lines.append("  " + "; ".join(verdict))
    if s["excluded"]:
        lines.append(f"  excluded ({len(s['excluded'])}):")
        lines += [f"    {e['hand']} 1/k={e['compliance']:g} f={np.round(e['force'], 1).tolist()}: {e['reason']}"
                  for e in s["excluded"]]
    if s["saturated_steps"]:
        lines.append(f"  note: {s['saturated_steps']} control steps had a motor at its effort limit "
                     f"(the law may not hold there)")
    if s["render_errors"]:
        lines.append(f"  video skipped: {s['render_errors'][0]}")
    lines.append(f"  wall time {s['wall_s']:.0f} s")
    return "\n".join(lines)
