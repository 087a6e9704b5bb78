"""box_lift compliance ablation (issue 3, "Must show"): the squeeze force is penetration x k.

Rows (``--trials`` seeded trials each, seeds 0..): the whole-body stepping turn of the planner
(base assist 'walk') instead of the waist turn; both hands stiff (1/k = 0) on the task's boxes;
the operator's default (1/k = 0.01 / mass, clipped); a heavy 2 kg box with the default rule and at
1/k 0.05, 0.02, 0.01 (both hands, every phase). Prints a markdown table and one JSON line.

Usage: ``python bench/box_ablation.py [--trials 20] [--workers 2] [--out runs/box_ablation]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def variants():
    from chip_vla.tasks import load_task
    from chip_vla.tasks.schema import Range

    base = load_task("box_lift")
    heavy = dataclasses.replace(base, scene=dataclasses.replace(base.scene, box_mass_kg=Range(2.0, 2.0)))
    step = dataclasses.replace(base, base_assist="walk", expert=dataclasses.replace(base.expert, turn_mode="step"))
    return [
        ("step_turn", "0.3-1.0 kg, default, turn by stepping (base assist 'walk')", step, None),
        ("stiff_both", "0.3-1.0 kg, both hands stiff", base, (0.0, 0.0)),
        ("default", "0.3-1.0 kg, default (0.01 / m)", base, None),
        ("heavy_default", "2 kg, default (0.005)", heavy, None),
        ("heavy_c0.05", "2 kg, 1/k = 0.05", heavy, (0.05, 0.05)),
        ("heavy_c0.02", "2 kg, 1/k = 0.02", heavy, (0.02, 0.02)),
        ("heavy_c0.01", "2 kg, 1/k = 0.01", heavy, (0.01, 0.01)),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/box_ablation")
    ap.add_argument("--only", default=None, help="comma-separated variant keys")
    args = ap.parse_args()
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    only = set(args.only.split(",")) if args.only else None
    res = {}
    lines = ["| box_lift variant | success | Wilson 95 % | mean t_success [s] | mean squeeze force L/R [N] | failures |",
             "|---|---|---|---|---|---|"]
    for key, label, spec, comp in variants():
        if only and key not in only:
            continue
        info = run_eval(spec, PolicySpec(compliance=comp), trials=args.trials, seed=args.seed, workers=args.workers,
                        out_dir=Path(args.out) / key)
        a = info.aggregated
        mean_f = [sum(e.mean_contact_force_n[k] for e in info.per_episode) / len(info.per_episode) for k in (0, 1)]
        ts = "-" if a.mean_success_time_s is None else f"{a.mean_success_time_s:.1f}"
        lines.append(f"| {label} | {a.n_success}/{a.n_episodes} ({a.pc_success:.0f} %) | "
                     f"[{a.pc_success_ci95[0]:.0f}, {a.pc_success_ci95[1]:.0f}] % | {ts} | "
                     f"{mean_f[0]:.1f} / {mean_f[1]:.1f} | {a.failure_modes} |")
        res[key] = {"success": a.pc_success / 100.0, "failures": a.failure_modes, "mean_contact_force_n": mean_f,
                    "mean_success_time_s": a.mean_success_time_s}
        print(lines[-1], flush=True)
    print("\n".join(lines))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
