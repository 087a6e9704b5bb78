"""Compliance demo: the G1 stands, each wrist is pushed with known forces at several 1/k (the library behind ``chip-vla compliance-demo``).

The library part is :func:`run_compliance_demo` (no argparse); ``chip-vla compliance-demo`` is a few lines over it.

What it does (issue 2, item 4): for each hand it runs a Hooke sweep with
:func:`chip_vla.runtime.experiments.push_trial` — the robot stands with the wrists at
:data:`~chip_vla.runtime.experiments.PUSH_POSE`, a constant force of each magnitude and sign along one
world axis is applied at the wrist site (``mj_applyFT``) for ``push_s`` seconds, and the steady-state
displacement (root frame, mean of the last ``avg_s``) is compared with ``(1/k) f``. Only pairs with
``(1/k)|f| <= max_pred_disp`` are pushed. The base assist is ``hold`` (the pelvis is softly welded
where it stood), exactly as in the Hooke test; the outputs say so.

Outputs in ``out_dir``: ``hooke.png`` (displacement vs force with the ideal 1/k lines),
``compliance_demo.mp4`` (scene camera + both head cameras, 20 fps of sim time, during a few pushes;
the pushing force is drawn as a red arrow at the wrist), ``compliance_demo.rrd`` (rerun: wrist
positions, forces, 1/k as time series per hand, the measured points, a few camera images) and
``results.json`` (every measured point, per-1/k fits, the assists that were on).

Each hand's sweep runs in its own process (``workers``, default 2) with its own simulation, so the
rerun time line ``sim_time`` restarts at 0 for each hand (entities ``/left/...`` and ``/right/...``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from chip_vla.app.compliance_report import concat_videos, plot_hooke, write_rerun
from chip_vla.runtime.control.factory import ControllerChoice

AXES = {"x": 0, "y": 1, "z": 2}
_ARROW_RGBA = (1.0, 0.15, 0.1, 1.0)


@dataclass(frozen=True)
class DemoConfig:
    """What the compliance demo pushes and records."""

    hands: tuple[str, ...] = ("left", "right")
    compliances: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05)  # 1/k [m/N]
    forces: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0)  # magnitudes [N]
    signs: tuple[int, ...] = (1, -1)
    axis: str = "x"  # world axis of the push (the robot faces +x)
    max_pred_disp: float = 0.1  # push only where (1/k)|f| <= this [m]
    settle_s: float = 1.5  # before each push [s]
    push_s: float = 2.5  # push duration [s]
    avg_s: float = 1.0  # steady state = mean of the last avg_s of the push [s]
    recover_s: float = 1.0  # after each push [s]
    video: bool = True
    video_pushes: int = 4  # pushes per hand that are rendered (the largest allowed +force of each 1/k)
    fps: float = 20.0  # video frames per second of sim time
    video_lead_s: float = 0.5  # a rendered push is filmed from this long before the force until recovered
    scene_size: tuple[int, int] = (480, 640)  # (H, W) of the scene view
    # 'orbit': a free camera 1.7 m from the pelvis, three-quarter view of the pushed side (the 10 cm
    # displacements are visible); 'scene': the model's fixed `scene` camera (whole robot, farther)
    video_camera: str = "orbit"
    log_hz: float = 50.0  # rerun time-series rate [Hz of sim time]
    workers: int = 2  # processes (one per hand at most); 1 = run in this process
    assist: str = "hold"  # base assist of the Hooke test (pelvis softly held)
    controller: ControllerChoice = ControllerChoice()  # the controller pushed: model-based, or learned (ONNX hybrid)

    def __post_init__(self) -> None:
        bad = [h for h in self.hands if h not in ("left", "right")]
        if bad or not self.hands:
            raise ValueError(f"DemoConfig.hands must be a non-empty subset of ('left', 'right'), got {self.hands}")
        if self.axis not in AXES:
            raise ValueError(f"DemoConfig.axis must be one of x, y, z, got {self.axis!r}")
        if any(not 0.0 <= c <= 0.05 for c in self.compliances):
            raise ValueError(f"DemoConfig.compliances must be in [0, 0.05] m/N, got {self.compliances}")
        if any(f <= 0 for f in self.forces):
            raise ValueError(f"DemoConfig.forces are magnitudes and must be > 0 N, got {self.forces}")
        if any(s not in (1, -1) for s in self.signs):
            raise ValueError(f"DemoConfig.signs must be +1/-1, got {self.signs}")
        if self.avg_s > self.push_s or self.avg_s <= 0:
            raise ValueError(f"DemoConfig.avg_s must be in (0, push_s={self.push_s}], got {self.avg_s}")
        if self.video_camera not in ("orbit", "scene"):
            raise ValueError(f"DemoConfig.video_camera must be 'orbit' or 'scene', got {self.video_camera!r}")
        if self.workers < 1:
            raise ValueError(f"DemoConfig.workers must be >= 1, got {self.workers}")

    def trials(self) -> list[tuple[float, float]]:
        """(1/k, signed force along the axis) pairs, in sweep order (same for every hand)."""
        return [(c, s * f) for c in self.compliances for f in self.forces for s in self.signs
                if c * f <= self.max_pred_disp + 1e-9]

    def video_trials(self) -> set[int]:
        """Indices (into :meth:`trials`) rendered to video: the largest allowed +force of each 1/k."""
        if not self.video or self.video_pushes <= 0:
            return set()
        best: dict[float, tuple[float, int]] = {}
        for i, (c, f) in enumerate(self.trials()):
            if f > 0 and (c not in best or f > best[c][0]):
                best[c] = (f, i)
        picks = [best[c][1] for c in sorted(best, reverse=True)]  # most compliant first
        return set(picks[: self.video_pushes])


# ----------------------------------------------------------------------------- worker (one hand)
_QUEUE = None
_MODELS: dict = {}


def _init_worker(queue) -> None:
    global _QUEUE
    _QUEUE = queue


def _hand_sweep(hand_name: str, cfg: DemoConfig, model_config, seg_path: str | None, progress=None) -> dict:
    """Run one hand's sweep in this process; returns points, time series, samples, video info."""
    import chip_vla  # noqa: F401 - sets MUJOCO_GL before mujoco loads
    from chip_vla.runtime import experiments as ex
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.sim.loop import SimControlLoop
    from chip_vla.runtime.sim.physics import BaseAssistConfig

    t_wall = time.perf_counter()
    hand = ex.HANDS.index(hand_name)
    g1 = _MODELS.get(model_config)
    if g1 is None:  # one model per process and config (several hands in one process share it)
        g1 = _MODELS[model_config] = build_model(model_config)

    class RecordingLoop(SimControlLoop):
        """SimControlLoop that calls ``hook`` after every control step (logging and rendering)."""

        hook = None

        def step(self, cmd):  # noqa: D102
            super().step(cmd)
            if self.hook is not None:
                self.hook(self, cmd)

    from chip_vla.runtime.control.factory import make_controller

    loop = RecordingLoop(g1, controller=make_controller(cfg.controller, g1),  # type: ignore[arg-type]
                         assist=BaseAssistConfig(mode=cfg.assist))
    loop.reset()
    hold = ex.move_to(loop, ex.PUSH_POSE)
    dt = loop.control_dt
    log_every = max(1, int(round(1.0 / (cfg.log_hz * dt))))
    frame_every = max(1, int(round(1.0 / (cfg.fps * dt))))
    series: dict[str, list] = {"t": [], "wrist_pos": [], "force": [], "compliance": [], "target": []}
    samples: list[dict] = []
    state = {"k": 0, "render": False, "trial": None, "sample_due": False}
    renderer = writer = None
    render_error: str | None = None
    vid = cfg.video_trials()
    if seg_path is not None and vid:
        from chip_vla.runtime.sim.render import Mp4Writer, RenderError, StereoRenderer

        try:
            renderer = StereoRenderer(g1, scene_size=cfg.scene_size)
            writer = Mp4Writer(seg_path, cfg.fps)
        except RenderError as e:
            render_error = str(e)
            renderer = None
    wrist_site = g1.site(f"{hand_name}_wrist")
    view = "scene"
    if renderer is not None and cfg.video_camera == "orbit":
        lookat = loop.sim.d.xpos[g1.root_body] + np.array([0.15, 0.0, 0.12])
        view = renderer.orbit_camera(lookat, 1.7, 120.0 if hand_name == "right" else -120.0, -15.0)

    def hook(lp, cmd):
        k = state["k"]
        state["k"] += 1
        if k % log_every == 0:
            pos, _ = lp.sim.three_point_r()
            series["t"].append(lp.sim.time)
            series["wrist_pos"].append(pos[1:3].copy())
            series["force"].append(lp.sim.external_force.copy())
            series["compliance"].append(np.asarray(cmd.compliance, float).copy())
            series["target"].append(cmd.targets.pos[1:3].copy())
        if renderer is not None and state["render"] and k % frame_every == 0 and lp.sim.time >= state["render_from"]:
            from chip_vla.runtime.sim.render import compose_frame

            d = lp.sim.d
            f_w = lp.sim.external_force[hand]
            arrows = []
            if np.linalg.norm(f_w) > 0:
                vec = f_w / np.linalg.norm(f_w) * float(np.clip(0.015 * np.linalg.norm(f_w), 0.08, 0.35))
                tip = d.site_xpos[wrist_site].copy()
                arrows.append((tip - vec, vec, _ARROW_RGBA))
            scene = renderer.scene(d, view, arrows=arrows)
            left, right = renderer.stereo(d)
            c, f = state["trial"]
            pos, _ = lp.sim.three_point_r()
            off = pos[1 + hand] - hold.targets.pos[1 + hand]
            push_on = bool(np.any(f_w))
            cap = (f"{hand_name} wrist  1/k = {c:.3f} m/N  F = {f:+.1f} N along {cfg.axis} "
                   f"{'ON' if push_on else '(not applied)'}\n"
                   f"offset from target: {100 * off[AXES[cfg.axis]]:+.1f} cm  (1/k)F = {100 * c * f:+.1f} cm\n"
                   f"t = {lp.sim.time:.2f} s   base assist: {cfg.assist}")
            writer.write(compose_frame(scene, left, right, cap))
            if state["sample_due"] and push_on and lp.sim.time >= state["sample_t"]:
                import cv2

                samples.append({"t": lp.sim.time, "trial": state["trial_ix"],
                                "scene": cv2.resize(scene, (scene.shape[1] // 2, scene.shape[0] // 2),
                                                    interpolation=cv2.INTER_AREA),
                                "left": left, "right": right})
                state["sample_due"] = False

    loop.hook = hook
    points = []
    for i, (c, f) in enumerate(cfg.trials()):
        F = np.zeros(3)
        F[AXES[cfg.axis]] = f
        state.update(render=i in vid, trial=(c, f), trial_ix=i, sample_due=i in vid,
                     render_from=loop.sim.time + cfg.settle_s - min(cfg.settle_s, cfg.video_lead_s),
                     sample_t=loop.sim.time + cfg.settle_s + 0.75 * cfg.push_s)  # camera sample for rerun
        t0 = loop.sim.time
        r = ex.push_trial(loop, hold, hand, c, F, settle_s=cfg.settle_s, push_s=cfg.push_s, avg_s=cfg.avg_s)
        ex.run_for(loop, hold, cfg.recover_s)
        state["render"] = False
        p = asdict(r)
        ax = AXES[cfg.axis]
        p.update(trial_ix=i, axis=cfg.axis, force_nominal=float(f), disp_along_signed=float(np.sign(f) * r.along),
                 force_axis=float(r.force[ax]), disp_axis=float(r.displacement[ax]),
                 t_start=t0, t_push=t0 + cfg.settle_s, t_end=loop.sim.time, rendered=i in vid)
        points.append(p)
        if progress is not None:
            progress(hand_name)
        elif _QUEUE is not None:
            _QUEUE.put(hand_name)
    n_frames = 0
    if writer is not None:
        n_frames = writer.n_frames
        writer.close()
    if renderer is not None:
        renderer.close()
    return {"hand": hand_name, "points": points, "assists": dict(loop.sim.assists),
            "series": {k: np.asarray(v) for k, v in series.items()}, "samples": samples,
            "video_segment": seg_path if n_frames else None, "video_frames": n_frames,
            "render_error": render_error, "control_dt": dt, "timestep": float(g1.model.opt.timestep),
            "saturated_steps": int(loop.stats.saturated_steps), "sim_s": loop.sim.time,
            "wall_s": time.perf_counter() - t_wall}


# ----------------------------------------------------------------------------- outputs
def fit_compliance(points: list[dict]) -> float | None:
    """Least-squares slope (through 0) of the displacement along the force vs the signed force [m/N]."""
    f = np.array([p["force_nominal"] for p in points if not p["excluded"]])
    d = np.array([p["disp_along_signed"] for p in points if not p["excluded"]])
    if len(f) == 0 or not np.any(f):
        return None
    return float(f @ d / (f @ f))


def summarize(points: list[dict], cfg: DemoConfig) -> list[dict]:
    """Per (hand, 1/k): the fitted slope, its relative error, max point error, max |displacement|."""
    out = []
    for hand in cfg.hands:
        for c in cfg.compliances:
            ps = [p for p in points if p["hand"] == hand and p["compliance"] == c]
            if not ps:
                continue
            slope = fit_compliance(ps)
            rels = [p["rel_err"] for p in ps if p["rel_err"] is not None and not p["excluded"]]
            out.append({
                "hand": hand, "compliance": c, "n_points": len(ps),
                "n_excluded": sum(1 for p in ps if p["excluded"]),
                "fit_compliance": slope,
                "fit_rel_err": (abs(slope - c) / c) if (slope is not None and c > 0) else None,
                "max_point_rel_err": max(rels) if rels else None,
                "max_abs_disp_m": max(float(np.linalg.norm(p["displacement"])) for p in ps),
                "max_force_n": max(abs(p["force_nominal"]) for p in ps),
                "signs_follow_force": all(np.sign(p["disp_axis"]) == np.sign(p["force_axis"])
                                          for p in ps if c > 0),
                "saturated_steps": sum(p["saturated_steps"] for p in ps),
                "max_head_pos_err_m": max(p["head_pos_err"] for p in ps),
                "max_head_rot_err_rad": max(p["head_rot_err"] for p in ps),
            })
    return out


def run_compliance_demo(out_dir: str | Path = "outputs/demo", config: DemoConfig | None = None,
                        model_config=None, progress: bool = True, reference: str | Path | None = None) -> dict:
    """Run the compliance demo and write its outputs to ``out_dir``; returns the summary dict.

    model_config: a :class:`~chip_vla.runtime.g1.G1ModelConfig` (default: the default G1).
    reference: the ``results.json`` of another run (e.g. the model-based controller's) whose points the
    Hooke plot shows beside this run's (crosses), labelled with its controller.
    The returned dict is what ``results.json`` holds, plus ``outputs`` (paths).
    """
    import multiprocessing as mp

    from tqdm import tqdm

    cfg = config or DemoConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    trials = cfg.trials()
    if not trials:
        raise ValueError(f"no (1/k, force) pair satisfies (1/k)|f| <= {cfg.max_pred_disp} m; "
                         f"compliances {cfg.compliances}, forces {cfg.forces}")
    total = len(trials) * len(cfg.hands)
    segs = {h: str(out / f".segment_{h}.mp4") if cfg.video else None for h in cfg.hands}
    bar = tqdm(total=total, desc="pushes", unit="push", disable=not progress, dynamic_ncols=True)
    results: list[dict] = []
    workers = min(cfg.workers, len(cfg.hands))
    try:
        if workers == 1:
            for h in cfg.hands:
                results.append(_hand_sweep(h, cfg, model_config, segs[h], progress=lambda _h: bar.update(1)))
        else:
            ctx = mp.get_context("spawn")  # a GL context or llvmpipe threads must not be forked
            queue = ctx.Queue()
            with ctx.Pool(workers, initializer=_init_worker, initargs=(queue,)) as pool:
                jobs = [pool.apply_async(_hand_sweep, (h, cfg, model_config, segs[h])) for h in cfg.hands]
                while not all(j.ready() for j in jobs):
                    try:
                        queue.get(timeout=0.2)
                        bar.update(1)
                    except Exception:  # noqa: BLE001 - queue.Empty
                        pass
                while not queue.empty():
                    queue.get()
                    bar.update(1)
                results = [j.get() for j in jobs]
    finally:
        bar.close()

    points = [p for r in results for p in r["points"]]
    ref = None
    if reference is not None:
        r = json.loads(Path(reference).read_text())
        ref = (r["points"], str(r.get("controller", "model")))
    png = plot_hooke(points, cfg, out / "hooke.png", reference=ref)
    mp4 = out / "compliance_demo.mp4"
    seg_list = [r["video_segment"] for r in results if r["video_segment"]]
    n_frames = concat_videos(seg_list, mp4, cfg.fps) if seg_list else 0
    for s in segs.values():
        if s and os.path.exists(s):
            os.remove(s)
    render_errors = sorted({r["render_error"] for r in results if r["render_error"]})
    assists = {"base_assist": cfg.assist,
               "base_assist_note": "the pelvis is softly welded where it stood (mode 'hold') for every push, "
                                   "as in the Hooke test of issue 2",
               "grasp_assist": "none (no grasp in this demo)",
               "measured": {r["hand"]: r["assists"] for r in results}}
    per_c = summarize(points, cfg)
    excluded = [{"hand": p["hand"], "compliance": p["compliance"], "force": p["force"], "reason": p["excluded"]}
                for p in points if p["excluded"]]
    summary = {
        "what": "Hooke's law at the wrists: constant force at the wrist site, steady displacement in the root "
                "frame (mean of the last avg_s of the push)",
        "config": asdict(cfg),
        "controller": cfg.controller.name,
        "assists": assists,
        "timestep_s": results[0]["timestep"], "control_dt_s": results[0]["control_dt"],
        "per_compliance": per_c,
        "excluded": excluded,
        "max_rel_err": max((s["max_point_rel_err"] for s in per_c if s["max_point_rel_err"] is not None),
                           default=None),
        "stiff_max_disp_m": max((s["max_abs_disp_m"] for s in per_c if s["compliance"] == 0), default=None),
        "saturated_steps": int(sum(r["saturated_steps"] for r in results)),
        "video_frames": n_frames,
        "render_errors": render_errors,
        "sim_s": {r["hand"]: r["sim_s"] for r in results},
        "wall_s": time.perf_counter() - t0,
        "points": points,
    }
    rrd = write_rerun(out / "compliance_demo.rrd", results, cfg, summary, png)
    outputs = {"plot": str(png), "video": str(mp4) if n_frames else None, "rerun": str(rrd),
               "results": str(out / "results.json")}
    summary["outputs"] = outputs
    summary["wall_s"] = time.perf_counter() - t0
    with open(out / "results.json", "w", encoding="utf-8") as f:
        json.dump(summary, f, indent=1, default=_json_default)
    return summary


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
