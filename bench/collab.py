"""Benchmark of the multi-robot pieces (issue 19): global 3-point tracking accuracy and two-robot sim speed.

Prints a table, then ends with ONE JSON line (the last line of stdout):

* **Global tracking** (``global_*``): one G1 under :class:`GlobalTrackingController` (model-based local
  controller, base assist ``walk``) follows seeded random **world-frame** 3-point trajectories that need
  walking: every 2.5 s the root path moves 0.2-0.5 m (forward / sideways) and turns up to +-0.4 rad,
  joined by minimum-jerk segments; the head target is the path plus the standing head offset, the wrist
  targets a reach pose that sways +-5 cm. Errors in the world frame after the first second: head position
  [m], head orientation (geodesic angle) [rad], wrist position [m]; mean (std) over seeds x time; the
  paper's global figures (Tab. I: 0.08 m, 0.08-0.09 rad) beside them. ``--noise`` adds the pose-estimate
  white noise of :class:`PoseNoiseConfig` (position std in m, yaw std in rad).
* **Two-robot speed** (``two_robot_sim_rtf``): two G1s in one scene (:mod:`chip_vla.runtime.sim.multi`),
  one controller each, arm motion, no rendering, one process: simulated s / wall s.

Usage: ``python bench/collab.py [--seeds 5] [--duration 10] [--noise 0.0]`` (about 5-10 min on a loaded
2-core machine with the defaults). Wall-time figures are printed with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

PAPER = {"pos_m": 0.08, "rot_rad": "0.08-0.09"}


def _trajectory(seed: int, duration: float, p0: np.ndarray, yaw0: float):
    """Waypoints (t, xy, yaw) of a random root path from (p0, yaw0)."""
    rng = np.random.default_rng(seed)
    pts = [(0.0, p0[:2].copy(), yaw0), (1.0, p0[:2].copy(), yaw0)]
    t, xy, yaw = 1.0, p0[:2].copy(), yaw0
    while t < duration:
        step = rng.uniform(0.2, 0.5)
        ang = rng.uniform(-np.pi / 2, np.pi / 2)  # forward or sideways
        xy = xy + step * np.array([np.cos(yaw + ang), np.sin(yaw + ang)])
        yaw = yaw + rng.uniform(-0.4, 0.4)
        t += 2.5
        pts.append((t, xy.copy(), yaw))
    return pts


def _targets_at(pts, t: float, z: float, sway_phase: float):
    from chip_vla.rotations import yaw_matrix
    from chip_vla.runtime.control.global_tracking import GlobalTargets
    from chip_vla.tasks.expert_base import min_jerk

    for (ta, xa, ya), (tb, xb, yb) in zip(pts, pts[1:], strict=False):
        if t <= tb:
            s = min_jerk((t - ta) / (tb - ta))
            xy, yaw = (1 - s) * xa + s * xb, (1 - s) * ya + s * yb
            break
    else:
        xy, yaw = pts[-1][1], pts[-1][2]
    R = yaw_matrix(yaw)
    base = np.array([xy[0], xy[1], z])
    head = base + R @ np.array([-0.004, 0.0, 0.394])
    sway = 0.05 * np.sin(2 * np.pi * 0.3 * t + sway_phase)
    wr = np.stack([base + R @ np.array([0.30 + sway, 0.22, 0.0]), base + R @ np.array([0.30 - sway, -0.22, 0.05])])
    return GlobalTargets(head, R, wr)


def global_tracking(seeds: int, duration: float, noise: float, path_root_offset: bool = False) -> dict:
    from chip_vla.rotations import rotation_angle
    from chip_vla.runtime.control.controller import ModelBasedController
    from chip_vla.runtime.control.global_tracking import (
        GlobalCommand,
        GlobalTrackingConfig,
        GlobalTrackingController,
        PoseNoiseConfig,
    )
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.sim.loop import SimControlLoop
    from chip_vla.runtime.sim.physics import BaseAssistConfig

    g1 = build_model()
    pos_e, rot_e, wr_e, falls, walked = [], [], [], 0, []
    for s in range(seeds):
        cfg = GlobalTrackingConfig(noise=PoseNoiseConfig(pos_noise_m=noise, yaw_noise_rad=noise, seed=s),
                                   path_root_offset=path_root_offset)
        ctrl = GlobalTrackingController(ModelBasedController(g1), cfg)
        loop = SimControlLoop(g1, ctrl, assist=BaseAssistConfig(mode="walk"))
        loop.reset()
        sim = loop.sim
        pr = sim.proprio()
        p0 = pr.base_pos.copy()
        pts = _trajectory(1000 + s, duration, p0, 0.0)
        n = int(duration / loop.control_dt)
        heads, rots, wrists = [], [], []
        for k in range(n):
            t = k * loop.control_dt
            tg = _targets_at(pts, t, p0[2], s)
            cmd = GlobalCommand(tg, np.full(2, 0.02), np.zeros(2), _targets_at(pts, t + cfg.preview_s, p0[2], s))
            pr = sim.proprio()
            mc = ctrl.step_global(cmd, pr)
            d = ctrl.diag
            if d is not None and d.planner is not None:
                sim.set_assist_target(d.planner.root_pos_w, d.planner.root_yaw_w, d.planner.stepping)
            sim.apply(mc)
            sim.step(loop.substeps)
            if sim.pelvis_height() < 0.45:
                falls += 1
                break
            if t >= 1.0:
                dd = sim.d
                heads.append(np.linalg.norm(dd.site_xpos[g1.site("head")] - tg.head_pos))
                rots.append(float(rotation_angle(dd.site_xmat[g1.site("head")].reshape(3, 3), tg.head_rot)))
                wrists.append(np.mean([np.linalg.norm(dd.site_xpos[g1.site(nm)] - tg.wrist_pos[i])
                                       for i, nm in enumerate(("left_wrist", "right_wrist"))]))
        walked.append(float(np.linalg.norm(sim.d.qpos[0:2] - p0[:2])))
        pos_e += heads
        rot_e += rots
        wr_e += wrists
        print(f"  seed {s}: head {np.mean(heads):.3f} m / {np.mean(rots):.3f} rad, wrists {np.mean(wrists):.3f} m, "
              f"walked {walked[-1]:.2f} m", flush=True)

    def ms(x):
        return float(np.mean(x)), float(np.std(x))

    return {"global_head_pos_err_m": ms(pos_e), "global_head_rot_err_rad": ms(rot_e),
            "global_wrist_pos_err_m": ms(wr_e), "global_falls": falls, "global_seeds": seeds,
            "global_duration_s": duration, "global_walked_m_mean": float(np.mean(walked)),
            "global_pose_noise": noise}


def two_robot_rtf(duration: float) -> dict:
    import torch

    torch.set_num_threads(1)
    from chip_vla.runtime.control.controller import ModelBasedController
    from chip_vla.runtime.control.types import BaseCommand, ControlInput
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.sim.multi import MultiControlLoop, MultiG1Sim, RobotPlacement, build_multi_spec

    pls = [RobotPlacement((-0.6, 0.0), 0.0), RobotPlacement((0.6, 0.0), np.pi)]
    model = build_multi_spec(pls).compile()
    g1 = build_model()
    sim = MultiG1Sim(model, pls)
    ctrls = [ModelBasedController(g1) for _ in pls]
    loop = MultiControlLoop(sim, ctrls, g1)
    loop.reset()
    base = [c.current_targets() for c in ctrls]
    n = int(duration / loop.control_dt)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n):
        cmds = []
        for i, b in enumerate(base):
            t = b.copy()
            t.pos[1:3, 2] += 0.05 * np.sin(2 * np.pi * 0.5 * k * loop.control_dt + i)
            cmds.append(ControlInput(t, np.full(2, 0.02), np.zeros(2), BaseCommand(height=0.74)))
        loop.step([lambda c, p, cm=cm: c.step(cm, p) for cm in cmds])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"two_robot_sim_rtf": duration / wall, "two_robot_sim_rtf_cpu": duration / cpu,
            "two_robot_duration_s": duration}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per tracking trajectory")
    ap.add_argument("--noise", type=float, default=0.0, help="pose-estimate white noise (m and rad)")
    ap.add_argument("--rtf-duration", type=float, default=10.0)
    ap.add_argument("--path-root-offset", action="store_true",
                    help="GlobalTrackingConfig.path_root_offset (the planner path shifted to the root at reset)")
    args = ap.parse_args()
    out = {}
    print("global 3-point tracking (world frame, walking):", flush=True)
    out.update(global_tracking(args.seeds, args.duration, args.noise, args.path_root_offset))
    out["path_root_offset"] = args.path_root_offset
    out.update(two_robot_rtf(args.rtf_duration))
    out["loadavg"] = os.getloadavg()
    hp, hr, wp = out["global_head_pos_err_m"], out["global_head_rot_err_rad"], out["global_wrist_pos_err_m"]
    print(f"\n| metric | measured mean (std) | paper (global, Tab. I) |\n|---|---|---|\n"
          f"| head position error [m] | {hp[0]:.3f} ({hp[1]:.3f}) | {PAPER['pos_m']} |\n"
          f"| head orientation error [rad] | {hr[0]:.3f} ({hr[1]:.3f}) | {PAPER['rot_rad']} |\n"
          f"| wrist position error [m] | {wp[0]:.3f} ({wp[1]:.3f}) | {PAPER['pos_m']} |\n"
          f"| falls | {out['global_falls']} / {args.seeds} | - |\n"
          f"| two-robot sim_rtf (wall / cpu) | {out['two_robot_sim_rtf']:.2f} / {out['two_robot_sim_rtf_cpu']:.2f} "
          f"| >= 2 per core |\n(load average {out['loadavg']})")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
