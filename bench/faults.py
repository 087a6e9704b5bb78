"""Fault injection (issue 17): closed-loop faults and disturbances in sim, and decoder fuzzing.

Closed loop: a ``TaskEnv`` episode driven by :class:`~chip_vla.runtime.rollout.PolicyRunner` whose chunks
come over ZMQ (tcp loopback) from a real :class:`~chip_vla.runtime.serving.policy_server.PolicyServer`.
The served policy is the task's **scripted expert** (``ServedExpert``: privileged, sim only; its
current action repeated as a 16-step chunk, one executed per query) — a named stand-in for a learned
policy, so that a disturbed episode can still succeed. Faults (sim time, seconds from reset):

* ``latency_spikes``: the server stalls 0.2, 1.0 and 2.0 s (longer than the client's timeout);
* ``server_death``: the server is stopped for 3 s and a new one started on the same port;
* ``camera_freeze`` / ``camera_drop``: the stereo render returns the last frame / raises, for 3 s;
* ``nan_state``: the state sent to the server carries a NaN for 1 s (the server refuses it);
* ``compliance_jump``: once the wiping hand touches, its 1/k is forced to 0 for 1 s, then to 0.05;
* ``push_20n_wiping_hand`` (mid-wipe, 1 s), ``torso_shove_40n`` (0.5 s) and ``box_1.5x_mass``
  (box_lift with the box's mass range x1.5): disturbances, run until the task ends (success reported;
  at most 45 s of sim time).

A fault is *survived* when the episode did not crash or fall, dropped nothing, and no grasp broke: the
force through the grasp weld stayed below the task's grasp-break limit as the grasp model defines it
(``break_force_n`` sustained for ``break_hold_s``; ``max_contact_force_n`` is that weld force's peak).
The instantaneous hand-contact peak (impacts included) is reported beside it
(``max_hand_contact_peak_n``). The runner's record (errors it held through) is printed.
Fuzzing: every decoder of ``tests/fuzz_targets.py`` gets ``--fuzz-examples`` hypothesis examples.

Prints a table, then one JSON line: ``faults_injected``, ``faults_survived``, ``falls``,
``max_contact_force_n``, ``hypothesis_examples_min`` (+ per scenario details).
DDS: ``dds_drop_1pct`` / ``dds_drop_20pct`` drop that share of the LowCmd samples the loopback robot
receives for 20 s (:mod:`fault_soak`; survived = no watchdog trip, the rollout ran its duration; the
loopback robot's pelvis is held, so falls are not measured there). ``--soak S``: the same stack for
S seconds, one JSON line with ``rss_growth_frac``, ``watchdog_trips``, ``missed_cmd_frac``.
Usage: ``python bench/faults.py [--soak 600]``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "bench"))

import numpy as np  # noqa: E402

from chip_vla import layout  # noqa: E402
from chip_vla.runtime.serving.policy_protocol import Schema  # noqa: E402

CLIENT_TIMEOUT_S = 0.15
UNTIL_DONE_CAP_S = 45.0  # disturbances run to the verdict, at most this long (the experts succeed in 19-24 s)


class ServedExpert:
    """The task's scripted expert as a served chunk policy (privileged: it reads the sim; bench only)."""

    def __init__(self, expert: Any, schema: Schema) -> None:
        self.expert, self.schema, self.calls = expert, schema, 0
        self.obs: Any = None  # the env observation of the current step (set by the loop)
        self.stall_s = 0.0  # > 0: sleep this long per request (a stalled server)

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> np.ndarray:
        if self.stall_s > 0:
            time.sleep(self.stall_s)
        state = np.asarray(obs["state"], np.float32)
        if not np.any(state):  # the runner's warm-up query (blank observation): do not advance the script
            return np.zeros((1, self.schema.chunk, layout.ACTION_DIM), np.float32)
        self.calls += 1
        a = np.asarray(self.expert.select_action(self.obs), np.float32)
        return np.repeat(a[None, None], self.schema.chunk, axis=1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclasses.dataclass
class Scenario:
    name: str
    task: str = "hold_and_wipe"
    sim_s: float = 12.0  # episode length unless the task ends first
    until_done: bool = False  # disturbances: run to the task's verdict (<= its time limit)
    hook: Callable[[Any, dict[str, Any]], None] | None = None  # called before every step with (env, ctx)
    mass_scale: float = 1.0


def _window(t: float, t0: float, t1: float) -> bool:
    return t0 <= t < t1


def _latency(env: Any, ctx: dict[str, Any]) -> None:
    t = env.time_s
    spikes = ((3.0, 0.2), (5.0, 1.0), (7.0, 2.0))
    ctx["served"].stall_s = next((CLIENT_TIMEOUT_S * 2 for t0, d in spikes if _window(t, t0, t0 + d)), 0.0)


def _death(env: Any, ctx: dict[str, Any]) -> None:
    t = env.time_s
    if _window(t, 4.0, 7.0) and ctx["server"] is not None:
        ctx["server"].stop()
        ctx["server"] = None
        ctx.setdefault("events", []).append(f"t={t:.2f}s server stopped")
    elif t >= 7.0 and ctx["server"] is None:
        ctx["server"] = ctx["start_server"]()
        ctx.setdefault("events", []).append(f"t={t:.2f}s server restarted")


def _camera(mode: str) -> Callable[[Any, dict[str, Any]], None]:
    """The runner's camera (its observation's stereo pair) freezes or drops frames for 3 s."""
    def hook(env: Any, ctx: dict[str, Any]) -> None:
        runner = ctx["runner"]
        if "real_observation" not in ctx:
            ctx["real_observation"] = runner.observation
            ctx["last"] = None

            def observation(obs: Any) -> dict[str, Any]:
                if _window(env.time_s, 4.0, 7.0):
                    if mode == "drop":
                        raise RuntimeError("camera frame dropped (injected)")
                    if ctx["last"] is not None:  # frozen: the last frame again, with the current state
                        return {**ctx["real_observation"](obs), "images": ctx["last"]["images"]}
                ctx["last"] = ctx["real_observation"](obs)
                return ctx["last"]

            runner.observation = observation
    return hook


def _nan_state(env: Any, ctx: dict[str, Any]) -> None:
    ctx["nan"] = _window(env.time_s, 5.0, 6.0)


def _compliance_jump(env: Any, ctx: dict[str, Any]) -> None:
    """1 s into the wipe, the board-holding (left, stiff) hand's 1/k jumps from 0 to 0.05 for 3 s."""
    runner, t = ctx["runner"], env.time_s
    if "touch_t" not in ctx and float(env.last_contact[1]) > 1.0:
        ctx["touch_t"] = t
        ctx.setdefault("events", []).append(f"t={t + 1:.2f}s board hand 1/k 0 -> 0.05 for 3 s (mid-wipe)")
    t0 = ctx.get("touch_t")
    if t0 is None:
        return
    right = float(ctx["served"].expert.comp[1])  # the wiping hand keeps the operator's choice
    on = t0 + 1.0 <= t < t0 + 4.0
    runner.cfg = dataclasses.replace(runner.cfg, compliance_override=(0.05, right) if on else None)


def _force(body: str, f_world: tuple[float, float, float], start: str | float, dur_s: float) -> Callable:
    def hook(env: Any, ctx: dict[str, Any]) -> None:
        import mujoco

        t = env.time_s
        if start == "contact" and "t0" not in ctx and float(env.last_contact[1]) > 1.0:
            ctx["t0"] = t + 1.0  # one second into the wipe
        t0 = ctx.get("t0") if start == "contact" else float(start)
        b = mujoco.mj_name2id(env.m, mujoco.mjtObj.mjOBJ_BODY, body)
        on = t0 is not None and _window(t, t0, t0 + dur_s)
        env.d.xfrc_applied[b, :3] = f_world if on else (0.0, 0.0, 0.0)
        if on and not ctx.get("logged"):
            ctx["logged"] = True
            ctx.setdefault("events", []).append(f"t={t:.2f}s {np.linalg.norm(f_world):.0f} N on {body} for {dur_s} s")
    return hook


SCENARIOS = [
    Scenario("baseline"),
    Scenario("latency_spikes", hook=_latency),
    Scenario("server_death", hook=_death),
    Scenario("camera_freeze", hook=_camera("freeze")),
    Scenario("camera_drop", hook=_camera("drop")),
    Scenario("nan_state", hook=_nan_state),
    Scenario("compliance_jump", sim_s=14.0, hook=_compliance_jump),
    Scenario("push_20n_wiping_hand", until_done=True, hook=_force("right_wrist_yaw_link", (-20.0, 0.0, 0.0),
                                                                  "contact", 1.0)),
    Scenario("torso_shove_40n", until_done=True, hook=_force("torso_link", (0.0, 40.0, 0.0), 5.0, 0.5)),
    Scenario("box_1.5x_mass", task="box_lift", until_done=True, mass_scale=1.5),
]


def run_scenario(sc: Scenario, seed: int) -> dict[str, Any]:
    from chip_vla.runtime.rollout import PolicyRunner, RunnerConfig
    from chip_vla.runtime.serving.policy_client import PolicyClient
    from chip_vla.runtime.serving.policy_server import PolicyServer
    from chip_vla.tasks import load_task
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.policy import make_expert

    task = load_task(sc.task)
    if sc.mass_scale != 1.0:
        r = task.scene.box_mass_kg
        task = dataclasses.replace(task, scene=dataclasses.replace(
            task.scene, box_mass_kg=dataclasses.replace(r, lo=r.lo * sc.mass_scale, hi=r.hi * sc.mass_scale)))
    env = TaskEnv(task, render=True)
    obs = env.reset(seed)
    expert = make_expert(task)
    expert.reset(env, seed)
    schema = Schema(image_size=32, instructions=(task.instruction,))
    served = ServedExpert(expert, schema)
    port = _free_port()

    def start_server() -> PolicyServer:
        return PolicyServer(served, f"tcp://127.0.0.1:{port}", schema=schema, name="served-expert", poll_ms=10).start()

    ctx: dict[str, Any] = {"served": served, "start_server": start_server, "server": start_server()}
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=CLIENT_TIMEOUT_S, schema=schema)
    runner = PolicyRunner(client, schema, "served-expert", RunnerConfig(n_action_steps=1))
    ctx["runner"] = runner
    runner.reset(env, seed)
    limit = min(task.time_limit_s, UNTIL_DONE_CAP_S) if sc.until_done else sc.sim_s
    t_wall = time.perf_counter()
    crashed, res = None, None
    try:
        while env.time_s < limit:
            if sc.hook is not None:
                sc.hook(env, ctx)
            served.obs = obs
            run_obs = obs
            if ctx.get("nan"):
                st = np.array(obs.state, dtype=np.float64)
                st[0] = np.nan
                run_obs = dataclasses.replace(obs, state=st)
            res = env.step(runner.select_action(run_obs))
            obs = res.obs
            if res.done:
                break
    except Exception as e:  # noqa: BLE001 - a crash is a result of the bench, not its end
        crashed = f"{type(e).__name__}: {e}"
    finally:
        if ctx["server"] is not None:
            ctx["server"].stop()
        client.close()
        runner.close()
    mode = res.failure_mode if res is not None else None
    peak = float(env.grasp.state.peak_weld_force_n)  # the force the grasp-break limit applies to
    contact_peak = float(np.max(env.contact_peak))  # instantaneous hand contact (impacts included)
    limit_n = float(task.grasp.break_force_n)
    breaks = [f"t={e.time:.2f}s {e.hand} grasp of {e.obj} broke at {e.force_n:.0f} N"
              for e in env.grasp.state.events if e.what == "break"]
    fell = mode == "fell"
    out = {"scenario": sc.name, "task": sc.task, "seed": seed, "sim_s": round(env.time_s, 2),
           "wall_s": round(time.perf_counter() - t_wall, 1), "crashed": crashed, "fell": fell,
           "failure_mode": mode, "success": bool(res.success) if res is not None else False,
           "max_contact_force_n": round(peak, 2), "max_hand_contact_peak_n": round(contact_peak, 2),
           "break_limit_n": limit_n, "grasp_breaks": breaks,
           "runner_errors": runner.stats["n_errors"],
           "record": runner.stats["errors"][:3] + ctx.get("events", []) + breaks, "expert_calls": served.calls}
    # below the limit as the grasp model defines it (sustained for break_hold_s): no grasp broke
    out["survived"] = crashed is None and not fell and not breaks and mode not in ("box_dropped", "board_dropped")
    env.close()
    return out


def fuzz(examples: int) -> dict[str, int]:
    from fuzz_targets import targets
    from hypothesis import HealthCheck, given, settings

    def count(target: Any) -> int:
        n = [0]

        @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        @given(target.strategy)
        def run(x: Any) -> None:
            target.check(x)
            n[0] += 1

        run()
        return n[0]

    return {name: count(target) for name, target in targets().items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz-examples", type=int, default=2000, help="hypothesis examples per decoder")
    ap.add_argument("--scenarios", default=",".join([*(s.name for s in SCENARIOS), "dds_drop_1pct", "dds_drop_20pct"]),
                    help="comma-separated subset")
    ap.add_argument("--seed", type=int, default=1000, help="episode seed (>= 1000: never a demonstration seed)")
    ap.add_argument("--soak", type=float, default=None, metavar="S",
                    help="only the soak: loopback robot + policy server + runner for S seconds")
    ap.add_argument("--robot-in-thread", action="store_true",
                    help="soak / DDS drops: run the loopback robot in a thread of the runner's process (default: "
                         "its own process, as the real robot is another machine)")
    args = ap.parse_args()
    if args.soak is not None:
        from fault_soak import soak

        r = soak(args.soak, robot_process=not args.robot_in_thread)
        load = os.getloadavg()
        print(f"soak {args.soak:.0f} s: {r}\nload average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
        print(json.dumps({**r, "load_avg_1m": round(load[0], 2)}))
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import logging

    import torch

    logging.getLogger("chip_vla.runtime.chunking").setLevel(logging.ERROR)  # one line per held step otherwise

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    chosen = set(args.scenarios.split(","))
    rows = []
    for k, sc in enumerate(s for s in SCENARIOS if s.name in chosen):
        r = run_scenario(sc, args.seed + k)
        rows.append(r)
        print(f"{r['scenario']:<22} {r['task']:<14} sim {r['sim_s']:6.1f} s wall {r['wall_s']:6.1f} s  "
              f"survived {str(r['survived']):<5} fell {str(r['fell']):<5} success {str(r['success']):<5} "
              f"weld {r['max_contact_force_n']:6.1f} N (break {r['break_limit_n']:.0f} sustained) contact peak "
              f"{r['max_hand_contact_peak_n']:6.1f} N  errors held "
              f"{r['runner_errors']:3d}  {r['failure_mode'] or ''} {'; '.join(r['record'])[:110]}", flush=True)
    for p in (0.01, 0.20):
        name = f"dds_drop_{int(p * 100)}pct"
        if name not in chosen:
            continue
        from fault_soak import soak

        t_s = time.perf_counter()
        try:
            d = soak(20.0, drop=p, warmup_s=5.0, robot_process=not args.robot_in_thread)
            ok = d["ended_by"] == "duration" and d["watchdog_trips"] == 0 and d["cmds_applied"] > 0
            r = {"scenario": name, "task": "loopback robot", "crashed": None, "fell": False, "success": ok,
                 "survived": ok, "max_contact_force_n": 0.0, "record": [f"{d['cmds_dropped']} LowCmd dropped, "
                                                                        f"ended by {d['ended_by']}"], **d}
        except Exception as e:  # noqa: BLE001 - a crash is a result
            r = {"scenario": name, "task": "loopback robot", "crashed": f"{type(e).__name__}: {e}", "fell": False,
                 "success": False, "survived": False, "max_contact_force_n": 0.0, "record": []}
        rows.append(r)
        print(f"{name:<22} loopback robot wall {time.perf_counter() - t_s:6.1f} s  survived {r['survived']}  "
              f"{r.get('record')} missed_cmd_frac {r.get('missed_cmd_frac')} overrun_frac {r.get('overrun_frac')}",
              flush=True)
    counts = {}
    if args.fuzz_examples > 0:
        t_f = time.perf_counter()
        counts = fuzz(args.fuzz_examples)
        print(f"fuzz: {counts} in {time.perf_counter() - t_f:.0f} s", flush=True)
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; total {time.perf_counter() - t0:.0f} s")
    faults = [r for r in rows if r["scenario"] != "baseline"]
    print(json.dumps({
        "faults_injected": len(faults), "faults_survived": sum(r["survived"] for r in faults),
        "falls": sum(r["fell"] for r in rows),
        "max_contact_force_n": max((r["max_contact_force_n"] for r in rows), default=None),
        "max_hand_contact_peak_n": max((r.get("max_hand_contact_peak_n", 0.0) for r in rows), default=None),
        "disturbed_success": {r["scenario"]: r["success"] for r in rows if r["scenario"] in (
            "push_20n_wiping_hand", "torso_shove_40n", "box_1.5x_mass")},
        "hypothesis_examples_min": min(counts.values()) if counts else 0, "hypothesis_examples": counts,
        "served_policy": "scripted expert behind the policy server (privileged stand-in for a learned policy)",
        "load_avg_1m": round(load[0], 2), "wall_s": round(time.perf_counter() - t0, 1),
        "scenarios": rows}, default=str))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
