"""Where a compiled-vs-reference verdict flip comes from (issue 15): one expert trial run in lockstep twice.

Runs the task's scripted expert on seed ``--seed`` twice, policy step by policy step: once with the compiled
controller (default) and once with the numpy reference (``--controller-impl python``: the controller and
the sim's coupling loop) — or, with ``--perturb EPS``, with the compiled controller again and one joint
angle of the initial state moved by EPS rad. Prints, as ONE JSON line, the first policy step at which the
two runs' ``qpos`` differ by more than 1e-12, 1e-9, 1e-6, 1e-3 and 1e-2 (with each run's held objects and
hand contact forces there), how each run ended, and the difference every 5 s.

Usage: ``python bench/parity_trace.py --task wipe_whiteboard --seed 4 [--perturb 1e-9]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

THRESHOLDS = (1e-12, 1e-9, 1e-6, 1e-3, 1e-2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="wipe_whiteboard")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--perturb", type=float, default=0.0, help="compiled vs compiled with one joint moved [rad]")
    a = ap.parse_args()
    from chip_vla.runtime.control.factory import ControllerChoice
    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.policy import make_expert

    spec = load_task(a.task)
    runs = {}
    for name, impl in (("compiled", "compiled"), ("other", "python" if a.perturb == 0 else "compiled")):
        env = TaskEnv(spec, controller=ControllerChoice(impl=impl))
        obs = env.reset(a.seed)
        if name == "other" and a.perturb:
            env.d.qpos[7] += a.perturb  # the first joint angle after the floating base
        expert = make_expert(spec)
        expert.reset(env, a.seed)
        runs[name] = {"env": env, "expert": expert, "obs": obs, "end": None}
    first: dict[str, dict] = {}
    every_5s = []
    for step in range(int(spec.time_limit_s * 20)):
        for r in runs.values():
            if r["end"] is None:
                res = r["env"].step(r["expert"].select_action(r["obs"]))
                r["obs"] = res.obs
                if res.done:
                    r["end"] = {"success": res.success, "failure_mode": res.failure_mode, "t_s": round(r["env"].time_s, 2)}
        ec, eo = runs["compiled"]["env"], runs["other"]["env"]
        diff = float(np.max(np.abs(ec.d.qpos - eo.d.qpos)))
        for thr in THRESHOLDS:
            if diff > thr and f"{thr:g}" not in first:
                first[f"{thr:g}"] = {"step": step, "t_s": round(step / 20, 2), "max_abs_qpos_diff": diff,
                                     "held": [list(e.grasp.state.held) for e in (ec, eo)],
                                     "hand_force_n": [np.round(e.last_contact, 1).tolist() for e in (ec, eo)]}
        if step % 100 == 0:
            every_5s.append([round(step / 20, 1), diff])
        if all(r["end"] is not None for r in runs.values()):
            break
    other = "python reference" if a.perturb == 0 else f"compiled, joint 0 + {a.perturb:g} rad"
    print(f"{a.task} seed {a.seed}: compiled vs {other}")
    for k, v in first.items():
        print(f"  |dq| > {k:>6s} first at t = {v['t_s']:6.2f} s (held {v['held']}, hand force {v['hand_force_n']} N)")
    print(f"  ends: compiled {runs['compiled']['end']}, other {runs['other']['end']}")
    print(json.dumps({"task": a.task, "seed": a.seed, "other": other, "first_exceed": first,
                      "ends": {k: r["end"] for k, r in runs.items()}, "max_abs_qpos_diff_every_5s": every_5s}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
