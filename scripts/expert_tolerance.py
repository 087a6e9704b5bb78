"""How precise must a policy's wrist targets be? The scripted teleoperator with its wrist errors injected.

    python scripts/expert_tolerance.py --task box_lift --bias-cm 0 1 2 3 --trials 10 --seed 1000 --out runs/tol

For each bias d the task's scripted teleoperator runs ``--trials`` seeded evaluation trials (the same seeds
for every d) with its wrist **position** targets offset by a constant d in a direction drawn per trial and
per hand (uniform on the sphere; a policy's error is mostly a bias held over seconds, not white noise),
plus optional white noise ``--noise-cm`` per step. Everything else (rotation, 1/k, closure, base) is the
expert's. The table gives success and the failure modes per d; each d's ``eval_info.json`` is under
``--out/bias_<d>cm``. A learned policy whose open-loop wrist error (``scripts/open_loop.py``) is e cm can
at best do what the expert does at d ≈ e.

Prints a table, then ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path

import numpy as np

_BIAS_ENV, _NOISE_ENV = "CHIP_VLA_TOL_BIAS_M", "CHIP_VLA_TOL_NOISE_M"  # read by the worker's factory


class OffsetExpert:
    """The task's scripted teleoperator with constant (per trial, per hand) + white wrist-position errors."""

    needs_images = False

    def __init__(self, spec, bias_m: float, noise_m: float) -> None:
        from chip_vla.tasks.policy import make_expert

        self.inner = make_expert(spec)
        self.bias_m, self.noise_m = bias_m, noise_m
        self.name = f"expert+bias{bias_m * 100:g}cm"

    def reset(self, env, seed: int) -> None:
        self.inner.reset(env, seed)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x70E]))
        u = self.rng.standard_normal((2, 3))
        self.offset = self.bias_m * u / np.linalg.norm(u, axis=1, keepdims=True)  # (hand, xyz) in the root frame

    def select_action(self, obs) -> np.ndarray:
        from chip_vla import layout

        a = np.array(self.inner.select_action(obs), dtype=np.float64)
        for k, point in enumerate(("left_wrist", "right_wrist")):
            sl = layout.ACTION[f"{point}.pos"]
            a[sl] += self.offset[k] + (self.rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else 0.0)
        return a

    def __getattr__(self, name: str):  # phase etc., which the evaluator's logs read from the expert
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)


def make(spec) -> OffsetExpert:
    """The ``import`` action-source factory (``PolicySpec(kind="import", target="expert_tolerance:make")``)."""
    return OffsetExpert(spec, float(os.environ.get(_BIAS_ENV, "0")), float(os.environ.get(_NOISE_ENV, "0")))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="box_lift", help="task id (default: box_lift)")
    p.add_argument("--bias-cm", type=float, nargs="+", default=[0.0, 1.0, 2.0, 3.0],
                   help="constant wrist-position errors to test [cm] (default: 0 1 2 3)")
    p.add_argument("--noise-cm", type=float, default=0.0, help="white noise per step on top [cm] (default: 0)")
    p.add_argument("--trials", type=int, default=10, help="trials per bias (default: 10)")
    p.add_argument("--seed", type=int, default=1000, help="seed of the first trial (default: 1000, evaluation seeds)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    p.add_argument("--out", type=Path, required=True, help="output folder (one eval_info.json per bias)")
    a = p.parse_args(argv)

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # the factory's module, for worker processes
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec
    from chip_vla.tasks.registry import load_task

    task = load_task(a.task)
    rows = []
    for d in a.bias_cm:
        os.environ[_BIAS_ENV], os.environ[_NOISE_ENV] = str(d / 100), str(a.noise_cm / 100)
        info = run_eval(task, PolicySpec(kind="import", target="expert_tolerance:make"), trials=a.trials,
                        seed=a.seed, workers=a.workers, out_dir=a.out / f"bias_{d:g}cm", plot=False)
        eps = info.per_episode
        fails = Counter(e.failure_mode for e in eps if not e.success)
        rows.append({"bias_cm": d, "success": sum(e.success for e in eps), "trials": len(eps),
                     "failures": dict(fails)})
        print(f"bias {d:4.1f} cm  noise {a.noise_cm:.1f} cm  {rows[-1]['success']:2d}/{len(eps)}  "
              + ", ".join(f"{k} {v}" for k, v in fails.most_common()), flush=True)
    print(json.dumps({"task": a.task, "noise_cm": a.noise_cm, "seed": a.seed, "rows": rows,
                      "load_avg_1min": round(os.getloadavg()[0], 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
