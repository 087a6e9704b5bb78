"""Benchmark of CHIP hindsight-perturbation training (issues 9 and 20, "Must show").

Evaluates the exported upper-body policies ``bench/chip_policies/{chip,falcon,noperturb}.onnx``
(trained by ``python -m chip_vla.chip.train``, exported by ``python -m chip_vla.chip.export``), each
run as the runtime's learned controller (:class:`chip_vla.runtime.control.learned_controller.LearnedController`)
on the fixed-base G1 upper body (:mod:`chip_vla.chip.evaluate`):

* ``compliance_slope_rel_err`` — |slope - 1|, slope = coefficient of the commanded (1/k)|f| in the
  least-squares fit ``d = slope (1/k)|f| + a |f| + b`` of the steady wrist displacement along the push
  (``a``: passive yield per newton, fitted when several |f| are tested) over held-out static poses,
  both hands, 1/k in {0, 0.005, 0.01, 0.02, 0.05} m/N x |f| in {2.5, 5, 10} N, only the feasible pairs
  (1/k)|f| <= 0.15 m, +-x/+-y/+-z of the root frame, constant step-onset pushes (training used
  random-direction trapezoids only);
* ``oracle_slope_rel_err`` — the same for the analytic Hooke oracle (IK to g + (1/k) f with the true
  force and its feed-forward, through the same PD and action clip), measured in the same run: the
  ceiling of this action space on this grid;
* ``track_pos_err_m`` / ``track_ori_err_rad`` — mean 3-point error against held-out reference clips,
  no force, the max over commanded 1/k in {0, 0.02, 0.05};
* ``track_ratio_vs_noperturb`` — CHIP's ``track_pos_err_m`` over the no-perturbation policy's;
* ``stiff_disp_m`` — mean displacement along a 10 N push at 1/k = 0.

Keys for the CHIP policy are bare; the baselines' keys are prefixed ``falcon_`` (forces, no compliance
input), ``noperturb_`` (no forces) and ``oracle_``. Prints a table, then ONE JSON line (the last line).

Usage: ``python bench/chip.py [--quick] [--policies DIR]`` (``--quick``: 3 clips of 6 s, 2 poses).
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
TARGETS = ("CHIP slope error <= 0.25 (oracle beside it); CHIP tracking <= 0.03 m and <= 1.2 x noperturb; "
           "FALCON slope error >= 0.7")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer clips/poses/forces")
    ap.add_argument("--policies", default=str(Path(__file__).resolve().parent / "chip_policies"))
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np

    from chip_vla.chip.evaluate import EvalConfig, evaluate_onnx, evaluate_oracle, quick_config

    cfg = quick_config() if a.quick else EvalConfig()
    t0 = time.time()
    fig: dict = {}
    rows = []
    for name, prefix in {**POLICIES, "oracle": "oracle_"}.items():
        path = Path(a.policies) / f"{name}.onnx"
        if name == "oracle":
            m = evaluate_oracle(cfg)
        elif not path.exists():
            print(f"{name}: {path} missing (train and export it first; see docs/chip.md)")
            continue
        else:
            m = evaluate_onnx(path, cfg)
        fig.update(m.to_dict(prefix))
        rows.append((name, m))
        per_cf: dict = {}
        for p in m.pushes:
            per_cf.setdefault((p["compliance"], p["force_n"]), []).append(p["disp_along_m"])
        print(f"\n== {name}: displacement along the push [cm], mean over trials  ({time.time() - t0:.0f} s, "
              f"load {os.getloadavg()[0]:.1f})")
        for (c, f), ds in sorted(per_cf.items()):
            print(f"  1/k = {c:.3f} m/N  |f| = {f:4.1f} N  measured {100 * sum(ds) / len(ds):6.2f}   "
                  f"predicted {100 * c * f:6.2f}   (n={len(ds)})")
        print("  tracking [cm, deg] by 1/k: " + ", ".join(
            f"{c}: {100 * v[0]:.2f} / {np.degrees(v[1]):.1f}" for c, v in m.track_by_compliance.items()))
    print("\n== Summary")
    print(f"{'policy':10s} {'slope':>7s} {'slope err':>10s} {'offset [cm]':>12s} {'passive [cm/N]':>15s} "
          f"{'track [cm]':>11s} {'track [deg]':>12s} {'stiff 10N [cm]':>15s}")
    for name, m in rows:
        print(f"{name:10s} {m.compliance_slope:7.3f} {m.compliance_slope_rel_err:10.3f} "
              f"{100 * m.compliance_intercept_m:12.2f} {100 * m.passive_compliance_m_per_n:15.3f} "
              f"{100 * m.track_pos_err_m:11.2f} {np.degrees(m.track_ori_err_rad):12.1f} {100 * m.stiff_disp_m:15.2f}")
    if "track_pos_err_m" in fig and "noperturb_track_pos_err_m" in fig:
        fig["track_ratio_vs_noperturb"] = round(fig["track_pos_err_m"] / fig["noperturb_track_pos_err_m"], 3)
    fig["bench_wall_s"] = round(time.time() - t0, 1)
    fig["mode"] = "quick" if a.quick else "full"
    fig["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(f"targets: {TARGETS}")
    print(json.dumps(fig), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
