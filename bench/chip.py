"""Benchmark of CHIP hindsight-perturbation training (issue 9, "Must show").

Evaluates the exported upper-body policies ``bench/chip_policies/{chip,falcon,noperturb}.onnx``
(trained by ``python -m chip_vla.chip.train``, exported by ``python -m chip_vla.chip.export``), each
run as the runtime's learned controller (:class:`chip_vla.runtime.control.learned_controller.LearnedController`)
on the fixed-base G1 upper body (:mod:`chip_vla.chip.evaluate`):

* ``compliance_slope_rel_err`` — |slope - 1|, slope = coefficient of the commanded (1/k)|f| in the
  least-squares fit ``d = slope (1/k)|f| + a |f| + b`` of the steady wrist displacement along the push
  (``a``: passive yield per newton, fitted when several |f| are tested) over held-out static poses,
  both hands, 1/k in {0, 0.005, 0.01, 0.02} m/N, |f| in {5, 10} N (quick: 10 N), +-x/+-y/+-z of the
  root frame, constant step-onset pushes (training used random-direction trapezoids only);
* ``track_pos_err_m`` — mean 3-point position error against held-out reference clips, no force;
* ``stiff_disp_m`` — mean displacement along a 10 N push at 1/k = 0.

Keys for the CHIP policy are bare; the baselines' keys are prefixed ``falcon_`` (forces, no compliance
input) and ``noperturb_`` (no forces). Prints a table, then ONE JSON line (the last line of stdout).

Usage: ``python bench/chip.py [--quick] [--policies DIR]`` (``--quick``: 4 clips, 2 poses, 10 N only;
about a minute per policy on a loaded 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

POLICIES = {"chip": "", "falcon": "falcon_", "noperturb": "noperturb_"}
TARGETS = "CHIP slope error <= 0.25; CHIP tracking <= 1.5 x noperturb; FALCON slope far from 1"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer clips/poses/forces")
    ap.add_argument("--policies", default=str(Path(__file__).resolve().parent / "chip_policies"))
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from chip_vla.chip.evaluate import EvalConfig, evaluate_onnx, quick_config

    cfg = quick_config() if a.quick else EvalConfig()
    t0 = time.time()
    fig: dict = {}
    rows = []
    for name, prefix in POLICIES.items():
        path = Path(a.policies) / f"{name}.onnx"
        if not path.exists():
            print(f"{name}: {path} missing (train and export it first; see docs/chip.md)")
            continue
        m = evaluate_onnx(path, cfg)
        fig.update(m.to_dict(prefix))
        rows.append((name, m))
        per_c = {}
        for p in m.pushes:
            per_c.setdefault(p["compliance"], []).append(p["disp_along_m"])
        print(f"\n== {name} ({path.name}): displacement along the push [cm], mean over trials")
        for c, ds in sorted(per_c.items()):
            f = cfg.forces_n
            print(f"  1/k = {c:.3f} m/N  measured {100 * sum(ds) / len(ds):6.2f}   "
                  f"predicted {100 * c * sum(f) / len(f):6.2f}   (n={len(ds)})")
    print("\n== Summary")
    print(f"{'policy':10s} {'slope':>7s} {'slope err':>10s} {'offset [cm]':>12s} {'track [cm]':>11s} {'stiff 10N [cm]':>15s}")
    for name, m in rows:
        print(f"{name:10s} {m.compliance_slope:7.3f} {m.compliance_slope_rel_err:10.3f} "
              f"{100 * m.compliance_intercept_m:12.2f} "
              f"{100 * m.track_pos_err_m:11.2f} {100 * m.stiff_disp_m:15.2f}")
    if "track_pos_err_m" in fig and "noperturb_track_pos_err_m" in fig:
        fig["track_ratio_vs_noperturb"] = round(fig["track_pos_err_m"] / fig["noperturb_track_pos_err_m"], 3)
    fig["bench_wall_s"] = round(time.time() - t0, 1)
    fig["mode"] = "quick" if a.quick else "full"
    print(f"targets: {TARGETS}")
    print(json.dumps(fig), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
