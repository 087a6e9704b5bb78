"""Where does a policy leave its teacher? The policy drives; the scripted teleoperator labels the same states.

    python scripts/expert_labels.py --checkpoint runs/NAME --task box_lift --seed 1002 [--every 0.5]

One trial: the learned policy's actions are executed; at every step the task's scripted teleoperator is also
asked for its action on the same state (its script keeps its own clock and phase, so this is what the
demonstrator would command *now*, DAgger-style). Every ``--every`` seconds a row gives the teleoperator's phase
and, for both, the wrist position targets (root frame, m), the pelvis height command and the left hand's
closure, then the measured wrist heights. The first row where they part is the failure's start; a policy that
stays in a phase the teleoperator has left is stalling (e.g. on a pause in the demonstrations).

Prints the table, then ONE JSON line (the end of the trial).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="run / checkpoint directory or .onnx export of the policy")
    p.add_argument("--task", default="box_lift", help="task id (default: box_lift)")
    p.add_argument("--seed", type=int, default=1000, help="trial seed (default: 1000, an evaluation seed)")
    p.add_argument("--every", type=float, default=0.5, help="seconds between rows (default: 0.5)")
    p.add_argument("--runtime", choices=("onnx", "torch"), default="onnx", help="how the checkpoint runs (default: onnx)")
    a = p.parse_args(argv)

    from chip_vla import layout
    from chip_vla.constants import FPS
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.policy import PolicySpec, make_expert, make_policy
    from chip_vla.tasks.registry import load_task

    task = load_task(a.task)
    policy = make_policy(PolicySpec(kind="checkpoint", checkpoint=a.checkpoint, runtime=a.runtime), task)
    teacher = make_expert(task)
    env = TaskEnv(task, render=True)
    obs = env.reset(a.seed)
    policy.reset(env, a.seed)
    teacher.reset(env, a.seed)
    wl, wr = layout.ACTION["left_wrist.pos"], layout.ACTION["right_wrist.pos"]
    height, close = layout.ACTION["base.height"], layout.ACTION["left.hand"]
    zl = layout.pose_slice("left_wrist", layout.STATE_POSES.start).start + 2
    zr = layout.pose_slice("right_wrist", layout.STATE_POSES.start).start + 2
    every = max(1, int(round(a.every * FPS)))

    def fmt(x: np.ndarray) -> str:
        return " ".join(f"{v:+.2f}" for v in x)

    print(f"{'t [s]':>5} {'phase':<10} | {'teacher: L xyz':<17} {'R xyz':<17} {'h':>4} {'cl':>3} | "
          f"{'policy: L xyz':<17} {'R xyz':<17} {'h':>4} {'cl':>3} | measured z L / R")
    while True:
        act = np.asarray(policy.select_action(obs), dtype=np.float64).reshape(-1)
        lab = np.asarray(teacher.select_action(obs), dtype=np.float64).reshape(-1)
        if env.steps % every == 0:
            s = np.asarray(obs.state, dtype=np.float64)
            print(f"{env.time_s:5.1f} {str(getattr(teacher, 'phase', '')):<10} | {fmt(lab[wl])} {fmt(lab[wr])} "
                  f"{float(lab[height][0]):4.2f} {float(lab[close][0]):3.1f} | {fmt(act[wl])} {fmt(act[wr])} "
                  f"{float(act[height][0]):4.2f} {float(act[close][0]):3.1f} | {s[zl]:+.2f} / {s[zr]:+.2f}", flush=True)
        res = env.step(act)
        obs = res.obs
        if res.done:
            break
    print(json.dumps({"task": a.task, "seed": a.seed, "success": bool(res.success), "failure_mode": res.failure_mode,
                      "time_s": round(env.time_s, 2)}))
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
