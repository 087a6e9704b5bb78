"""Measured experiments of bench/controller.py, one per worker job (the worker side).

Each job builds what it needs on the process's one G1 model and returns a plain dict.
"""

from __future__ import annotations

import numpy as np

HOOKE_F = (2.0, 5.0, 10.0, 20.0)
HOOKE_C = (0.01, 0.02, 0.05)


# ----------------------------------------------------------------------------- jobs (worker side)
_G1 = None


def _g1():
    global _G1
    if _G1 is None:
        import chip_vla  # noqa: F401 - MUJOCO_GL before mujoco
        from chip_vla.runtime.g1 import build_model

        _G1 = build_model()
    return _G1


def hooke_entries(quick: bool) -> list[tuple[float, tuple[float, float, float]]]:
    """(1/k, world force) entries: the issue's sweep, or a reduced one (max allowed force per 1/k)."""
    all_dirs = [(ax, sg) for ax in range(3) for sg in (1, -1)]
    # quick: two directions per 1/k, together all six (+x -y | +z -x | +y -z | -x +z)
    quick_dirs = {0.0: [(0, 1), (1, -1)], 0.01: [(2, 1), (0, -1)], 0.02: [(1, 1), (2, -1)], 0.05: [(0, -1), (2, 1)]}
    out = []
    for c in (0.0, *HOOKE_C):
        forces = [f for f in HOOKE_F if c * f <= 0.1 + 1e-9]
        if quick:
            forces = forces[-1:]  # the largest force allowed for this 1/k
        for f in forces:
            for ax, sg in (quick_dirs[c] if quick else all_dirs):
                F = [0.0, 0.0, 0.0]
                F[ax] = sg * f
                out.append((c, tuple(F)))
    return out


def job_hooke(hand: int, entries) -> dict:
    """The procedure of experiments.hooke_sweep on an explicit entry list (assist 'hold')."""
    from chip_vla.runtime import experiments as ex

    loop = ex.make_loop(_g1(), "hold")
    hold = ex.move_to(loop, ex.PUSH_POSE)
    res = []
    for c, F in entries:
        r = ex.push_trial(loop, hold, hand, c, np.array(F, float))
        ex.run_for(loop, hold, 1.0)  # recover
        d = ex.to_dict(r)
        d["force_world"] = list(F)
        res.append(d)
    return {"kind": "hooke", "hand": hand, "results": res}


def job_both_hands(c_left: float = 0.02, c_right: float = 0.05, f_left=(0.0, 4.0, 0.0),
                   f_right=(0.0, -2.0, 0.0), settle_s: float = 1.5, push_s: float = 2.5, avg_s: float = 1.0) -> dict:
    """Both wrists pushed at once with different 1/k (outward along y), assist 'hold'."""
    from chip_vla.runtime import experiments as ex
    from chip_vla.runtime.control.types import ControlInput

    loop = ex.make_loop(_g1(), "hold")
    hold = ex.move_to(loop, ex.PUSH_POSE)
    comp = np.array([c_left, c_right])
    cmd = ControlInput(hold.targets, comp, hold.hands, hold.base)
    n = max(1, int(round(avg_s / loop.control_dt)))
    x0 = ex.run_for(loop, cmd, settle_s, record=True)[-n:].mean(0)
    loop.sim.external_force[0] = f_left
    loop.sim.external_force[1] = f_right
    x1 = ex.run_for(loop, cmd, push_s, record=True)[-n:].mean(0)
    loop.sim.external_force[:] = 0
    R = loop.sim.d.xmat[loop.g1.root_body].reshape(3, 3)
    out = []
    for k, (c, f) in enumerate(((c_left, f_left), (c_right, f_right))):
        fr = R.T @ np.asarray(f, float)
        disp = x1[1 + k] - x0[1 + k]
        along = float(disp @ fr / np.linalg.norm(fr))
        out.append({"hand": ("left", "right")[k], "compliance": c, "force": fr.tolist(), "along": along,
                    "rel_err": abs(along - c * np.linalg.norm(fr)) / (c * np.linalg.norm(fr)),
                    "displacement": disp.tolist()})
    return {"kind": "both", "results": out, "assists": dict(loop.sim.assists)}


def job_switch() -> dict:
    from chip_vla.runtime import experiments as ex

    r = ex.switch_trial(_g1())
    return {"kind": "switch", "settle_s": r.settle_s, "disp_before": r.disp_before, "tol": r.tol,
            "assists": {"base_assist": "hold"}}


def job_tracking(c: float, seeds, duration_s: float) -> dict:
    from chip_vla.runtime import experiments as ex

    r = ex.tracking_trial(c, seeds=list(seeds), duration_s=duration_s, g1=_g1())
    return {"kind": "tracking", **ex.to_dict(r)}


def job_stand(duration_s: float) -> dict:
    from chip_vla.runtime import experiments as ex

    return {"kind": "stand", **ex.to_dict(ex.stand_trial(duration_s, g1=_g1()))}


def job_squat() -> dict:
    from chip_vla.runtime import experiments as ex

    return {"kind": "squat", **ex.to_dict(ex.squat_trial(g1=_g1()))}


def job_locomotion(kind: str) -> dict:
    from chip_vla.runtime import experiments as ex

    return {"kind": "loco", **ex.to_dict(ex.locomotion_trial(kind, "walk", g1=_g1()))}
