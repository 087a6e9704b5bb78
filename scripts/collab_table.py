"""Print a Tab. II-style markdown table from `chip-vla collab` / `python -m chip_vla.tasks.collab.evaluate` outputs.

    python scripts/collab_table.py outputs/collab/t20_C_box35_c0.04 outputs/collab/t20_H_box35_c0.04 ...
    python scripts/collab_table.py --label C=outputs/collab/t20_C_* --label H=outputs/collab/t20_H_*

One row per output folder (its ``eval_info.json``): object, 1/k, the base assist, success with the Wilson 95 %
interval, failure modes, trials lifted >= 10 cm at any time, mean held seconds of the 5 s window, the mean over
trials of the largest hand's mean contact force, wall seconds per trial and the planner's friction budget.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from pathlib import Path

from chip_vla.tasks.results import wilson_interval

HEADER = ("| setting | object | 1/k [m/N] | base assist | success | Wilson 95 % | failure modes | lifted >= 10 cm "
          "| mean held [s] of 5 | mean hand force [N] | wall s / trial | friction budget [kg] |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def _mean(x: list[float]) -> str:
    return f"{sum(x) / len(x):.1f}" if x else "-"


def row(label: str, folder: Path) -> str:
    d = json.loads((folder / "eval_info.json").read_text())
    eps, fb = d["per_episode"], d["collab"]["friction_budget"]
    n, k = len(eps), sum(bool(e["success"]) for e in eps)
    lo, hi = wilson_interval(k, n)
    modes = d["aggregated"].get("failure_modes") or {}
    fails = ", ".join(f"{m} {c}" for m, c in sorted(modes.items(), key=lambda x: -x[1])) or "–"
    lifted = sum(bool(e["layout"].get("lifted_ever")) for e in eps)
    held = [e["layout"].get("held_s") for e in eps if e["layout"].get("held_s") is not None]
    force = [max(e["hand_contact_force_n"]["mean_n"]) for e in eps if e.get("hand_contact_force_n")]
    wall = sum(e["wall_s"] for e in eps) / max(n, 1)
    return (f"| {label} | {fb['object']} | {fb['compliance']:g} | {d['assists']['base_assist']} | {k}/{n} "
            f"| [{100 * lo:.0f}, {100 * hi:.0f}] % | {fails} | {lifted}/{n} | {_mean(held)} | {_mean(force)} "
            f"| {wall:.0f} | {fb['budget_kg']:.3f} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folders", nargs="*", type=Path, help="output folders, each with an eval_info.json")
    p.add_argument("--label", action="append", default=[], metavar="NAME=GLOB",
                   help="folders matching GLOB (those with an eval_info.json), labelled NAME in the first column "
                        "(repeatable)")
    a = p.parse_args(argv)
    items = [("", f) for f in a.folders]
    for spec in a.label:
        name, _, pattern = spec.partition("=")
        found = [Path(f) for f in sorted(glob.glob(pattern))]
        for f in found:
            if not (f / "eval_info.json").is_file():
                print(f"skipped {f}: no eval_info.json yet (still running?)", file=sys.stderr)
        items += [(name, f) for f in found if (f / "eval_info.json").is_file()]
    missing = [str(f) for _, f in items if not (f / "eval_info.json").is_file()]
    if not items or missing:
        p.error(f"no eval_info.json in: {', '.join(missing) or '(no folders given)'}")
    print(HEADER)
    for label, f in items:
        print(row(label, f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
