"""Seeded trials of the collaborative grasp -> ``eval_info.json`` (the project's shape), PNG summary, mp4s.

Trial ``i`` uses seed ``seed + i`` (the object's pose variation); the scene is compiled once and reused.
Beyond the shared shape, each ``per_episode`` entry carries ``hand_contact_force_n`` (peak / mean per hand,
``r0_left, r0_right, r1_left, r1_right``) and ``plan`` (squeeze force, friction budget, cone usage); the
top level carries ``collab`` (object, 1/k, friction budget, pose-noise model) and ``assists``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from chip_vla.tasks.collab.objects import get_object
from chip_vla.tasks.collab.planner import plan_grasp
from chip_vla.tasks.collab.trial import CollabConfig, CollabWorld, run_collab_trial
from chip_vla.tasks.plots import plot_summary
from chip_vla.tasks.results import Aggregated, EvalInfo, _json_default

FAILURE_MODES = ("knee_collision", "slipped", "pushed_away", "fell", "not_placed")


def friction_budget_row(cfg: CollabConfig) -> dict:
    """The planner's budget for the nominal object pose at the commanded 1/k (raises if ungraspable)."""
    obj = get_object(cfg.object).with_pose((0.0, 0.0), 0.0)
    plan = plan_grasp(obj, cfg.grasp_config(), cfg.geometry)
    return {"object": obj.name, "mass_kg": obj.mass, "compliance": cfg.compliance, **plan.summary()}


def run_collab_eval(cfg: CollabConfig, trials: int, seed: int, out: str | Path, video: bool = False,
                    progress: bool = True) -> EvalInfo:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    budget = friction_budget_row(cfg)  # an ungraspable object fails here, before any simulation
    if progress:
        print(f"friction budget: {json.dumps(budget)}", flush=True)
    t0 = time.perf_counter()
    world = CollabWorld(cfg)
    eps, hands = [], []
    for i in range(trials):
        vid = str(out / "videos" / f"trial_{i:03d}_seed{seed + i}.mp4") if video else None
        res, h = run_collab_trial(world, seed + i, episode_ix=i, video=vid)
        eps.append(res)
        hands.append(h)
        if progress:
            print(f"trial {i} seed {seed + i}: {'success' if res.success else res.failure_mode} "
                  f"(max rise progress {res.max_reward:.2f}, wall {res.wall_s:.0f} s)", flush=True)
    info = EvalInfo(task=f"collab_{cfg.object}", instruction=f"two robots lift the {cfg.object} together",
                    policy="scripted_collab", seed=seed, time_limit_s=eps[0].time_s if eps else 0.0,
                    assists={"base_assist": cfg.base_assist, "grasp_assist": False},
                    controller={"mode": "global_3point", "unidirectional": cfg.unidirectional,
                                "compliance": cfg.compliance},
                    per_episode=tuple(eps), aggregated=Aggregated.of(eps, time.perf_counter() - t0))
    d = info.to_dict()
    for e, h in zip(d["per_episode"], hands, strict=True):
        e["hand_contact_force_n"] = h
    d["collab"] = {"config": asdict(cfg), "friction_budget": budget, "failure_modes": list(FAILURE_MODES)}
    path = out / "eval_info.json"
    path.write_text(json.dumps(d, indent=2, default=_json_default) + "\n", encoding="utf-8")
    plot_summary(info, out / "summary.png")
    return info


def config_with(cfg: CollabConfig, settings: list[str]) -> CollabConfig:
    """``cfg`` with ``KEY=VALUE`` overrides (VALUE as JSON, else a string); ``script.``, ``geometry.``,
    ``grasp.`` and ``noise.`` keys set the nested configs, e.g. ``geometry.comfort_reach=0.45``."""
    from dataclasses import replace

    top: dict = {}
    nested: dict[str, dict] = {}
    for s in settings:
        key, sep, raw = s.partition("=")
        if not sep:
            raise ValueError(f"--set {s!r}: expected KEY=VALUE")
        try:
            val = json.loads(raw)
        except json.JSONDecodeError:
            val = raw
        head, dot, tail = key.partition(".")
        if dot:
            nested.setdefault(head, {})[tail] = val
        else:
            top[key] = val
    for head, kw in nested.items():
        top[head] = replace(getattr(cfg, head), **kw)
    return replace(cfg, **top)


def main(argv: list[str] | None = None) -> int:
    """``python -m chip_vla.tasks.collab.evaluate`` = ``chip-vla collab`` (robots at their stances) with any
    :class:`CollabConfig` field set by ``--set KEY=VALUE`` (the settings of docs/collab.md's measured rows)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m chip_vla.tasks.collab.evaluate")
    p.add_argument("--object", default="box35")
    p.add_argument("--compliance", type=float, default=0.04)
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--out", required=True)
    p.add_argument("--video", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)
    cfg = config_with(CollabConfig(object=a.object, compliance=a.compliance, start_back_m=0.0), a.set)
    info = run_collab_eval(cfg, a.trials, a.seed, a.out, video=a.video)
    ag = info.aggregated
    lifted = sum(bool(e.layout.get("lifted_ever")) for e in info.per_episode)
    lo, hi = ag.pc_success_ci95
    print(f"{a.object} at 1/k {a.compliance:g} {a.set}: success {ag.n_success}/{ag.n_episodes} (Wilson 95 % "
          f"[{lo:.0f}, {hi:.0f}] %), lifted {lifted}, failures {ag.failure_modes}; {a.out}/eval_info.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
