"""Benchmark of the simulated G1 + compliant local controller (issue 2, "Must show").

Prints a table, then ends with ONE JSON line (the last line of stdout) with the figures:

* Hooke's law — ``compliance_rel_err_max`` over 1/k in {0.01, 0.02, 0.05} x f in {2, 5, 10, 20} N x
  (+-x, +-y, +-z) with (1/k) f <= 0.1 m, at the right wrist (full mode: both wrists, one after the
  other), excluding entries whose ``excluded`` reason is set (each is printed with its reason);
  ``stiff_disp_20n_m`` (max |displacement| at 1/k = 0, 20 N). Procedure of
  ``experiments.hooke_sweep`` (``push_trial`` per entry); the **base assist is 'hold'** (pelvis
  softly held) for every push, as the issue allows. Plus both hands pushed at once with different 1/k.
* ``switch_settle_s`` (1/k 0.05 -> 0 during a 2 N push, back within 1 cm), assist 'hold';
* ``track_pos_err_m`` / ``track_rot_err_rad`` (max over 1/k in {0, 0.02, 0.05}; per-1/k keys too),
  seeded smooth random 3-point trajectories, assist off;
* ``stand_falls`` (random arm motion, assist off), ``squat_min_height_m`` (assist off), turn 90 deg and
  walk 1 m (assist 'walk');
* ``controller_step_ms`` (mean wall time of ``ModelBasedController.step`` alone, the default compiled
  implementation) and ``controller_step_ms_python`` (the Python reference, ``ControllerConfig(impl="python")``)
  measured on the same recorded inputs, the two calls interleaved step by step so that both see the
  same machine load; their ratio ``controller_step_speedup`` (and the same from CPU time); ``sim_rtf``
  (physics + controller, one process, no rendering, sim s / wall s over a standing run with arm
  motion; ``sim_rtf_python`` with the reference controller and the Python coupling loop),
  ``stereo_render_fps`` (left+right 128 px pairs per second of the ``hold_and_wipe`` scene, seed 0,
  decimated meshes), ``stereo_render_fps_bare`` (the robot alone) and ``stereo_render_fps_full_mesh``
  (the robot alone, ``G1ModelConfig(visual_max_faces=None)``).

The measured experiments run in 2 worker processes; the timing figures are measured afterwards in
the main process with the workers gone (other load on the machine still counts: the load average is
printed with them).

Usage: ``python bench/controller.py [--quick] [--workers 2]``. ``--quick``: fewer Hooke
directions/forces, 3 tracking seeds x 5 s, 15 s stand (about a minute on 2 cores);
default: the full sweep, 20 tracking seeds x 10 s, 60 s stand (a few minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

TRACK_C = (0.0, 0.02, 0.05)
AXIS_NAMES = "xyz"
TARGETS = {  # figure: (comparison, bound) — issue 2
    "compliance_rel_err_max": ("<=", 0.15),
    "stiff_disp_20n_m": ("<=", 0.01),
    "switch_settle_s": ("<=", 1.0),
    "track_pos_err_m": ("<=", 0.02),
    "track_rot_err_rad": ("<=", 0.10),
    "squat_min_height_m": ("<=", 0.55),
    "stand_falls": ("<=", 0),
    "controller_step_ms": ("<=", 0.5),
    "controller_step_speedup": (">=", 2.5),
    "sim_rtf": (">=", 10.0),
    "stereo_render_fps": (">=", 40.0),
}


import controller_jobs  # noqa: E402
from controller_jobs import HOOKE_C, _g1, hooke_entries  # noqa: E402


def _run(job) -> dict:
    name, args = job
    t = time.perf_counter()
    out = getattr(controller_jobs, name)(*args)
    out["wall_s"] = time.perf_counter() - t
    return out


from controller_timing import task_scene, time_controller, time_render, time_step_interleaved  # noqa: E402


# ----------------------------------------------------------------------------- report
def _fmt(v, nd=4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    return f"{v:.{nd}g}"


def _check(name: str, v) -> str:
    if name not in TARGETS or v is None:
        return ""
    op, b = TARGETS[name]
    ok = v <= b if op == "<=" else v >= b
    return f"{'ok  ' if ok else 'MISS'} ({op} {b:g})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced run (about a minute)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes for the experiments")
    args = ap.parse_args(argv)
    quick = args.quick
    T0 = time.perf_counter()

    n_seeds, track_s, stand_s = (3, 5.0, 15.0) if quick else (20, 10.0, 60.0)
    rtf_s, n_pairs, n_pairs_full = (5.0, 30, 8) if quick else (20.0, 100, 20)
    entries = hooke_entries(quick)
    hands = (1,) if quick else (1, 0)
    jobs: list[tuple[str, tuple]] = []
    chunk = 2 if quick else 4  # Hooke entries per job: balances the two workers
    for h in hands:
        for i in range(0, len(entries), chunk):
            jobs.append(("job_hooke", (h, entries[i:i + chunk])))
    seed_chunk = 3 if quick else 5
    for c in TRACK_C:
        for i in range(0, n_seeds, seed_chunk):
            jobs.append(("job_tracking", (c, range(i, min(n_seeds, i + seed_chunk)), track_s)))
    jobs += [("job_stand", (stand_s,)), ("job_both_hands", ()), ("job_switch", ()), ("job_squat", ()),
             ("job_locomotion", ("turn",)), ("job_locomotion", ("walk",))]
    # longest first
    cost = {"job_hooke": lambda a: 5.0 * len(a[1]) + 1.5, "job_tracking": lambda a: (a[2] + 1) * len(a[1]),
            "job_stand": lambda a: a[0], "job_both_hands": lambda a: 5.5, "job_switch": lambda a: 7.5,
            "job_squat": lambda a: 9.0, "job_locomotion": lambda a: 7.0}
    jobs.sort(key=lambda j: -cost[j[0]](j[1]))

    import chip_vla  # noqa: F401
    from chip_vla.runtime.g1 import G1ModelConfig, build_model

    print(f"bench/controller.py {'--quick' if quick else '(full)'}: {len(jobs)} jobs on {args.workers} workers "
          f"({len(entries) * len(hands)} Hooke pushes, {n_seeds} tracking seeds x {track_s:g} s per 1/k, "
          f"{stand_s:g} s stand)", file=sys.stderr, flush=True)
    results: list[dict] = []
    if args.workers <= 1:
        for j in jobs:
            results.append(_run(j))
        g1 = _g1()
        g1_full = build_model(G1ModelConfig(visual_max_faces=None))
    else:
        import multiprocessing as mp

        from tqdm import tqdm

        # fork after importing mjlab and building the model once here (saves each worker ~5-10 s of
        # imports); nothing has created a GL context or started worker threads yet
        g1 = _g1()
        ctx = mp.get_context("fork" if sys.platform == "linux" else "spawn")
        with ctx.Pool(args.workers) as pool:
            it = pool.imap_unordered(_run, jobs)
            g1_full = build_model(G1ModelConfig(visual_max_faces=None))  # for the render timing
            for r in tqdm(it, total=len(jobs), desc="experiments", unit="job", file=sys.stderr):
                results.append(r)
    t_exp = time.perf_counter() - T0

    timing = time_controller(g1, rtf_s)
    timing_py = time_controller(g1, rtf_s, impl="python")
    inter = time_step_interleaved(g1, timing.pop("inputs")[: int(round(2.0 / timing["control_dt_s"]))])
    timing_py.pop("inputs")
    load = os.getloadavg()
    g1_task, d_task = task_scene("hold_and_wipe", 0)
    rend = time_render(g1_task, n_pairs, d_task)
    rend_bare = time_render(g1, n_pairs)
    rend_full = time_render(g1_full, n_pairs_full)
    load2 = os.getloadavg()

    # ---------------------------------------------------------------- Hooke
    hooke = [r for x in results if x["kind"] == "hooke" for r in x["results"]]
    hooke.sort(key=lambda r: (r["hand"], r["compliance"], np.linalg.norm(r["force"]), r["force_world"]))
    print("\n== Hooke's law (base assist 'hold': the pelvis is softly held for the push test; "
          "force at the wrist site, displacement in the root frame, mean of the last 1 s of a 2.5 s push)")
    print(f"{'hand':5s} {'1/k':>6s} {'force (world) N':>17s} {'along m':>9s} {'c|f| m':>7s} {'rel err':>8s} "
          f"{'|d| m':>8s} {'head m':>8s} {'head rad':>8s} {'sat':>4s}  excluded")
    for r in hooke:
        fw = r["force_world"]
        ax = int(np.argmax(np.abs(fw)))
        fs = f"{fw[ax]:+5.0f} {AXIS_NAMES[ax]}"
        print(f"{r['hand']:5s} {r['compliance']:6.3f} {fs:>17s} {r['along']:9.4f} "
              f"{r['compliance'] * np.linalg.norm(r['force']):7.3f} "
              f"{'-' if r['rel_err'] is None else f'{100 * r['rel_err']:.1f} %':>8s} "
              f"{np.linalg.norm(r['displacement']):8.4f} {r['head_pos_err']:8.5f} {r['head_rot_err']:8.5f} "
              f"{r['saturated_steps']:4d}  {r['excluded'] or ''}")
    law = [r for r in hooke if r["compliance"] in HOOKE_C]
    law_in = [r for r in law if not r["excluded"]]
    excluded = [r for r in law if r["excluded"]]
    for r in excluded:
        print(f"EXCLUDED {r['hand']} 1/k={r['compliance']} f={r['force_world']}: {r['excluded']}")
    rel_max = max((r["rel_err"] for r in law_in), default=None)
    per_c_err = {f"compliance_rel_err_max_c{c:g}": max((r["rel_err"] for r in law_in if r["compliance"] == c),
                                                       default=None) for c in HOOKE_C}
    stiff = [r for r in hooke if r["compliance"] == 0 and abs(np.linalg.norm(r["force"]) - 20.0) < 1e-6]
    stiff_disp = max((float(np.linalg.norm(r["displacement"])) for r in stiff), default=None)
    stiff_all = max((float(np.linalg.norm(r["displacement"])) for r in hooke if r["compliance"] == 0), default=None)
    hooke_sat = int(sum(r["saturated_steps"] for r in hooke))
    head_pos = max((r["head_pos_err"] for r in hooke), default=None)
    head_rot = max((r["head_rot_err"] for r in hooke), default=None)
    both = next(x for x in results if x["kind"] == "both")
    print("both hands at once (assist 'hold'): " + "; ".join(
        f"{b['hand']} 1/k={b['compliance']} |f|={np.linalg.norm(b['force']):.0f} N: along {b['along']:.4f} m, "
        f"rel err {100 * b['rel_err']:.1f} %" for b in both["results"]))

    # ---------------------------------------------------------------- switch, tracking, balance
    sw = next(x for x in results if x["kind"] == "switch")
    tr: dict[float, dict] = {}
    for c in TRACK_C:
        rs = [x for x in results if x["kind"] == "tracking" and x["compliance"] == c]
        n = sum(x["n_trajectories"] for x in rs)
        avg = {k: sum(x[k] * x["n_trajectories"] for x in rs) / n
               for k in ("pos_err_m", "rot_err_rad", "head_pos_err_m", "head_rot_err_rad")}
        tr[c] = {**avg, "n": n, "fell": sum(x["fell"] for x in rs), "assists": rs[0]["assists"]}
    stand = next(x for x in results if x["kind"] == "stand")
    squat = next(x for x in results if x["kind"] == "squat")
    loco = {x["name"]: x for x in results if x["kind"] == "loco"}

    print(f"\n== Online switching (assist 'hold'): 1/k 0.05 -> 0 under a 2 N push: displaced "
          f"{sw['disp_before']:.4f} m before, back within {sw['tol']} m after {_fmt(sw['settle_s'])} s")
    print(f"\n== Tracking (assist off; {n_seeds} seeded smooth random 3-point trajectories x {track_s:g} s, "
          f"errors averaged after the first 1 s)")
    print(f"{'1/k':>6s} {'wrist pos m':>12s} {'wrist rot rad':>14s} {'head pos m':>11s} {'head rot rad':>13s} "
          f"{'falls':>5s}")
    for c, v in tr.items():
        print(f"{c:6.3f} {v['pos_err_m']:12.4f} {v['rot_err_rad']:14.4f} {v['head_pos_err_m']:11.4f} "
              f"{v['head_rot_err_rad']:13.4f} {v['fell']:5d}")
    print("\n== Balance")
    print(f"stand {stand['duration_s']:.0f} s with random arm motion (assist {stand['assists'].get('base_assist')}): "
          f"fell={stand['fell']}, min pelvis height {stand['min_height_m']:.3f} m")
    print(f"squat (assist {squat['assists'].get('base_assist')}): min pelvis height {squat['min_height_m']:.3f} m, "
          f"back to {squat['final_height_m']:.3f} m, fell={squat['fell']}")
    for k, v in loco.items():
        print(f"{k} (assist {v['assists'].get('base_assist')}): yaw change {np.rad2deg(v['yaw_change_rad']):.1f} deg, "
              f"distance {v['distance_m']:.3f} m, min height {v['min_height_m']:.3f} m, fell={v['fell']}")

    # ---------------------------------------------------------------- timing
    print(f"\n== Timing (main process, workers finished; load average {load[0]:.2f} / {load2[0]:.2f} on "
          f"{os.cpu_count()} CPUs; {platform.processor() or platform.machine()})")
    print(f"controller step (ModelBasedController.step alone, compiled): {timing['controller_step_ms']:.3f} ms mean, "
          f"{timing['controller_step_ms_p95']:.3f} ms p95; control dt {timing['control_dt_s'] * 1e3:.0f} ms, "
          f"physics dt {timing['physics_dt_s'] * 1e3:.1f} ms; {timing['controller_step_cpu_ms']:.3f} ms of CPU time")
    print(f"  python reference in the loop: {timing_py['controller_step_ms']:.3f} ms mean "
          f"({timing_py['controller_step_cpu_ms']:.3f} ms CPU)")
    print(f"  interleaved on the same {inter['n']} inputs: compiled {inter['ms']['compiled']:.3f} ms "
          f"(median {inter['ms_median']['compiled']:.3f}, CPU {inter['ms_cpu']['compiled']:.3f}), python "
          f"{inter['ms']['python']:.3f} ms (median {inter['ms_median']['python']:.3f}, CPU "
          f"{inter['ms_cpu']['python']:.3f}): speedup {inter['ms']['python'] / inter['ms']['compiled']:.2f} "
          f"(CPU {inter['ms_cpu']['python'] / inter['ms_cpu']['compiled']:.2f})")
    print(f"sim RTF (physics + controller, no rendering, standing with arm motion, assist off): "
          f"{timing['sim_rtf']:.2f} ({timing['rtf_sim_s']:.1f} sim s in {timing['rtf_wall_s']:.1f} wall s; "
          f"{timing['sim_rtf_cpu']:.2f} per CPU second); python reference: {timing_py['sim_rtf']:.2f} "
          f"({timing_py['sim_rtf_cpu']:.2f} per CPU second)")
    print(f"stereo render, hold_and_wipe scene: {rend['fps']:.1f} pairs/s at {rend['size'][0]}x{rend['size'][1]} "
          f"(decimated meshes, {rend['faces']} faces); robot alone {rend_bare['fps']:.1f}; robot alone, full meshes "
          f"({rend_full['faces']} faces): {rend_full['fps']:.1f} pairs/s; renderer MUJOCO_GL="
          f"{os.environ.get('MUJOCO_GL')}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}; per CPU second "
          f"(all render threads): {rend['fps_cpu']:.1f} / {rend_bare['fps_cpu']:.1f} / {rend_full['fps_cpu']:.1f}")
    print("(the *_cpu figures divide by CPU time instead of wall time: what an unloaded core would give)")

    fig = {
        "compliance_rel_err_max": rel_max, **per_c_err,
        "compliance_n_points": len(law_in), "compliance_n_excluded": len(excluded),
        "stiff_disp_20n_m": stiff_disp, "stiff_disp_max_m": stiff_all,
        "both_hands_rel_err_max": max(b["rel_err"] for b in both["results"]),
        "hooke_saturated_steps": hooke_sat, "hooke_head_pos_err_max_m": head_pos,
        "hooke_head_rot_err_max_rad": head_rot,
        "switch_settle_s": sw["settle_s"],
        "track_pos_err_m": max(v["pos_err_m"] for v in tr.values()),
        "track_rot_err_rad": max(v["rot_err_rad"] for v in tr.values()),
        **{f"track_pos_err_m_c{c:g}": v["pos_err_m"] for c, v in tr.items()},
        **{f"track_rot_err_rad_c{c:g}": v["rot_err_rad"] for c, v in tr.items()},
        "track_head_pos_err_m": max(v["head_pos_err_m"] for v in tr.values()),
        "track_head_rot_err_rad": max(v["head_rot_err_rad"] for v in tr.values()),
        "track_falls": sum(v["fell"] for v in tr.values()),
        "squat_min_height_m": squat["min_height_m"], "squat_fell": squat["fell"],
        "stand_falls": int(stand["fell"]), "stand_s": stand["duration_s"],
        "turn_yaw_deg": float(np.rad2deg(loco["turn"]["yaw_change_rad"])), "turn_fell": loco["turn"]["fell"],
        "walk_distance_m": loco["walk"]["distance_m"], "walk_fell": loco["walk"]["fell"],
        "controller_step_ms": timing["controller_step_ms"], "sim_rtf": timing["sim_rtf"],
        "controller_step_ms_python": timing_py["controller_step_ms"], "sim_rtf_python": timing_py["sim_rtf"],
        "controller_step_ms_median": timing["controller_step_ms_median"],
        "controller_step_ms_python_median": timing_py["controller_step_ms_median"],
        "sim_rtf_python_cpu": timing_py["sim_rtf_cpu"],
        "controller_step_speedup": inter["ms"]["python"] / inter["ms"]["compiled"],
        "controller_step_speedup_cpu": inter["ms_cpu"]["python"] / inter["ms_cpu"]["compiled"],
        "controller_step_ms_interleaved": inter["ms"]["compiled"],
        "controller_step_ms_python_interleaved": inter["ms"]["python"],
        "stereo_render_fps": rend["fps"], "stereo_render_fps_bare": rend_bare["fps"],
        "stereo_render_fps_full_mesh": rend_full["fps"], "stereo_render_fps_bare_cpu": rend_bare["fps_cpu"],
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
        "stereo_size": rend["size"][:2], "stereo_scene": "hold_and_wipe seed 0",
        "controller_step_cpu_ms": timing["controller_step_cpu_ms"], "sim_rtf_cpu": timing["sim_rtf_cpu"],
        "stereo_render_fps_cpu": rend["fps_cpu"], "stereo_render_fps_full_mesh_cpu": rend_full["fps_cpu"],
    }
    fig["assists"] = {
        "hooke": "base_assist=hold (pelvis softly held)", "both_hands": both["assists"]["base_assist"],
        "switch": "hold", "tracking": tr[TRACK_C[0]]["assists"].get("base_assist"),
        "stand": stand["assists"].get("base_assist"), "squat": squat["assists"].get("base_assist"),
        "turn": loco["turn"]["assists"].get("base_assist"), "walk": loco["walk"]["assists"].get("base_assist"),
        "sim_rtf": timing["assists"].get("base_assist"), "grasp_assist": "none",
    }
    fig["targets_missed"] = [k for k in TARGETS if fig.get(k) is None or _check(k, fig[k]).startswith("MISS")]
    fig["mode"] = "quick" if quick else "full"
    fig["load_avg_1min"] = load[0]
    fig["load_avg_1min_render"] = load2[0]
    fig["bench_wall_s"] = time.perf_counter() - T0
    fig["experiments_wall_s"] = t_exp

    print("\n== Summary")
    for k in TARGETS:
        print(f"{k:26s} {_fmt(fig[k]):>10s}  {_check(k, fig[k])}")
    print(f"{'stereo_render_fps_full_mesh':26s} {_fmt(fig['stereo_render_fps_full_mesh']):>10s}")
    print(f"wall time {fig['bench_wall_s']:.0f} s ({'quick' if quick else 'full'})")
    print(json.dumps(fig, default=lambda o: o.item() if isinstance(o, np.generic) else str(o)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
