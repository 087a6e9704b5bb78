"""Soak of the robot stack for bench/faults.py ``--soak S``: loopback robot + policy server + runner.

Two processes, as on the real robot: the MuJoCo G1 as a robot over DDS in its own process
(``start_sim_robot(process=True)``, assist ``hold``; ``robot_process=False`` runs it in a thread of this
process instead, which shares the interpreter lock with everything below); here, the DDS robot backend (500 Hz commands, watchdog), a :class:`~chip_vla.runtime.serving.policy_server.PolicyServer`
on tcp loopback serving ``HoldPolicy`` (the measured 3-point poses at its first query, held; a
stand-in for a learned policy), and the asynchronous :class:`~chip_vla.runtime.rollout.PolicyRunner`
with a fake camera. ``drop`` drops that fraction of the LowCmd samples the robot receives (DDS
loss injected on the loopback robot's side, ``SimRobotConfig.drop_cmd_frac``).

Figures: ``rss_growth_frac`` (resident memory after the soak vs after a 20 s warm-up),
``watchdog_trips`` (the backend fell to damping), ``missed_cmd_frac`` (500 Hz command ticks the
backend skipped, over all ticks), ``overrun_frac`` (ticks that started late), the sim robot's
applied / dropped / rejected command counts.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from chip_vla import layout

DOMAIN = 57


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


class HoldPolicy:
    """Holds the measured head / wrist poses of its first (non-blank) query; stiff hands, no base motion."""

    def __init__(self, chunk: int = 16) -> None:
        self.chunk, self.hold = chunk, None

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> np.ndarray:
        state = np.asarray(obs["state"], np.float64)
        if self.hold is None and np.any(state):
            a = np.zeros(layout.ACTION_DIM)
            a[:27] = state[29:56]  # head, left wrist, right wrist: pos + rot6d (the state's measured poses)
            a[layout.ACTION_COMPLIANCE] = 0.02
            a[-1] = 0.74  # base height [m]
            self.hold = a
        a = self.hold if self.hold is not None else np.zeros(layout.ACTION_DIM)
        return np.repeat(a[None, None].astype(np.float32), self.chunk, axis=1)


def soak(duration_s: float, drop: float = 0.0, warmup_s: float = 20.0, seed: int = 1000,
         watchdog_s: float | None = None, robot_process: bool = True) -> dict[str, Any]:
    """watchdog_s: the backend's command/state timeouts [s] (None: RobotConfig's default, 0.1 s)."""
    from chip_vla.runtime.control.controller import ModelBasedController
    from chip_vla.runtime.control.motor_limits import MotorLimits
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.robot.cameras import FakeFrameSource
    from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotConfig
    from chip_vla.runtime.robot.robot_rollout import RobotSession, run_robot_rollout
    from chip_vla.runtime.robot.sim_robot import SimRobotConfig, start_sim_robot
    from chip_vla.runtime.rollout import PolicyRunner, RunnerConfig
    from chip_vla.runtime.serving.policy_client import PolicyClient
    from chip_vla.runtime.serving.policy_protocol import Schema
    from chip_vla.runtime.serving.policy_server import PolicyServer
    from chip_vla.tasks import load_task

    g1 = build_model()
    sim_cfg = SimRobotConfig(domain_id=DOMAIN, assist="hold", drop_cmd_frac=drop, drop_seed=seed)
    handle = start_sim_robot(sim_cfg, process=True) if robot_process else start_sim_robot(sim_cfg, g1)
    from chip_vla.runtime.robot.watchdog import WatchdogConfig

    cfg = RobotConfig(domain_id=DOMAIN) if watchdog_s is None else RobotConfig(
        domain_id=DOMAIN, watchdog=WatchdogConfig(command_timeout_s=watchdog_s, state_timeout_s=watchdog_s))
    robot = DDSRobot(cfg, limits=MotorLimits.from_model(g1))
    task = load_task("hold_and_wipe")
    schema = Schema(image_size=32, instructions=(task.instruction,))
    server = PolicyServer(HoldPolicy(), "tcp://127.0.0.1:0", schema=schema, name="hold", poll_ms=10).start()
    client = PolicyClient(server.endpoint, timeout_s=1.0, schema=schema)
    runner = PolicyRunner(client, schema, "hold", RunnerConfig(asynchronous=True))
    try:
        # everything that loads (the compiled controller from numba's cache, imports) before the 500 Hz
        # command thread starts: a load holds the interpreter lock for ~0.5 s, which the thread would lose
        session = RobotSession(robot, ModelBasedController(g1), FakeFrameSource(32, 32), task)
        robot.start()
        warm = run_robot_rollout(session, runner, duration_s=warmup_s, seed=seed)
        rss0 = rss_bytes()
        lost0, ticks0, over0 = robot.stats.lost_ticks, robot.stats.ticks, robot.stats.overruns
        t0, c0 = time.monotonic(), time.process_time()
        res = run_robot_rollout(session, runner, duration_s=duration_s, seed=seed)
        wall, cpu = time.monotonic() - t0, time.process_time() - c0
        lost, ticks, overruns = (robot.stats.lost_ticks - lost0, robot.stats.ticks - ticks0,
                                 robot.stats.overruns - over0)
        rss1 = rss_bytes()
    finally:
        runner.close()
        client.close()
        server.stop()
        robot.stop()
        sim_stats = handle.stop()
    st = res.robot
    modes = [m for m in (st.get("mode_log") or []) if "damping" in str(m)]
    return {"soak_s": duration_s, "soak_wall_s": round(wall, 1), "ended_by": res.ended_by, "warmup_ended_by":
            warm.ended_by, "steps": res.steps, "rss_start_mb": round(rss0 / 2**20, 1),
            "rss_end_mb": round(rss1 / 2**20, 1), "rss_growth_frac": round((rss1 - rss0) / rss0, 4),
            "watchdog_trips": int(res.ended_by == "damping") + len(modes),
            "missed_cmd_frac": round(lost / max(ticks + lost, 1), 5),
            "overrun_frac": round(overruns / max(ticks, 1), 4), "ticks": ticks,
            "late_control_steps": res.late_control_steps, "policy_errors": res.policy["n_errors"],
            "robot_process": robot_process, "runner_cpu_frac": round(cpu / max(wall, 1e-9), 3),
            "sim_robot_cpu_frac": round(sim_stats.cpu_s / max(sim_stats.wall_s, 1e-9), 3), "sim_robot_late_frac": round(sim_stats.late_steps / max(sim_stats.steps, 1), 4),
            "cmd_drop_injected": drop, "cmds_dropped": sim_stats.cmds_dropped, "cmds_applied": sim_stats.cmds_applied,
            "cmds_rejected": dict(sim_stats.cmds_rejected)}
