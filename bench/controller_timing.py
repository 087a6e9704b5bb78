"""Timing helpers of bench/controller.py (main process): controller step, sim RTF, stereo render.

Each returns wall and CPU figures; the bench prints them with the machine's load average.
"""

from __future__ import annotations

import time

import numpy as np


# ----------------------------------------------------------------------------- timing (main process)
def time_controller(g1, seconds: float, impl: str = "compiled") -> dict:
    """Standing with smooth random arm motion (assist off): controller.step alone, and sim RTF.

    impl "python": the reference controller and the Python per-substep coupling loop."""
    from chip_vla.runtime import experiments as ex
    from chip_vla.runtime.control.controller import ControllerConfig
    from chip_vla.runtime.control.types import ControlInput, ThreePoint
    from chip_vla.runtime.sim.loop import SimControlLoop

    loop = SimControlLoop(g1, controller_config=ControllerConfig(impl=impl))
    loop.sim.coupling_impl = impl
    loop.reset()
    for _ in range(20):  # warm-up (first calls load the numba kernels from their disk cache), then start over
        loop.step(loop.hold_input())
    loop.reset()
    hold = loop.hold_input()
    ctrl = loop.controller
    step_times: list[float] = []
    step_cpu: list[float] = []
    proprios: list = []
    inner = ctrl.step

    def timed_step(cmd, pr):
        proprios.append(pr)
        t, c = time.perf_counter(), time.thread_time()
        out = inner(cmd, pr)
        step_times.append(time.perf_counter() - t)
        step_cpu.append(time.thread_time() - c)
        return out

    ctrl.step = timed_step  # instance attribute: the loop calls self.controller.step
    t = np.arange(0, seconds, loop.control_dt)
    pos, rot = ex.smooth_targets(np.random.default_rng(1), t, ThreePoint(
        np.vstack([hold.targets.pos[0], ex.PUSH_POSE - np.array([0.05, 0, 0.08])]), hold.targets.rot), 0.08, 0.3)
    ramp = np.clip(t / 1.0, 0, 1)[:, None, None]
    pos = (1 - ramp) * hold.targets.pos[None] + ramp * pos
    cmds = [ControlInput(ThreePoint(pos[i], rot[i]), np.full(2, 0.02), np.zeros(2), hold.base) for i in range(len(t))]
    sim0 = loop.sim.time
    w0, c0 = time.perf_counter(), time.thread_time()
    for c in cmds:
        loop.step(c)
    wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
    sim = loop.sim.time - sim0
    st = np.array(step_times[5:]) * 1e3
    return {"controller_step_ms": float(st.mean()), "controller_step_ms_p95": float(np.percentile(st, 95)),
            "controller_step_ms_median": float(np.median(st)),
            "controller_step_cpu_ms": float(np.mean(step_cpu[5:]) * 1e3), "sim_rtf_cpu": sim / cpu,
            "sim_rtf": sim / wall, "rtf_sim_s": sim, "rtf_wall_s": wall, "control_dt_s": loop.control_dt,
            "physics_dt_s": float(g1.model.opt.timestep), "fell": bool(ex.fallen(loop)),
            "assists": dict(loop.sim.assists), "inputs": list(zip(cmds, proprios, strict=True))}


def time_step_interleaved(g1, inputs, repeats: int = 3) -> dict:
    """The compiled and the Python controller fed the same recorded (command, proprio) sequence, their
    calls alternating step by step (so machine load hits both alike): mean wall / CPU ms per step each."""
    from chip_vla.runtime.control.controller import ControllerConfig, ModelBasedController

    ctrls = {impl: ModelBasedController(g1, ControllerConfig(impl=impl)) for impl in ("compiled", "python")}
    wall = {k: [] for k in ctrls}
    cpu = {k: [] for k in ctrls}
    for c in ctrls.values():  # warm-up: the kernels' first calls
        c.reset(inputs[0][1])
        for cmd, pr in inputs[:5]:
            c.step(cmd, pr)
    for _ in range(repeats):
        for c in ctrls.values():
            c.reset(inputs[0][1])
        for i, (cmd, pr) in enumerate(inputs):
            for k, c in ctrls.items():
                t, tc = time.perf_counter(), time.thread_time()
                c.step(cmd, pr)
                if i >= 5:
                    wall[k].append(time.perf_counter() - t)
                    cpu[k].append(time.thread_time() - tc)
    ms = {k: 1e3 * float(np.mean(v)) for k, v in wall.items()}
    ms_cpu = {k: 1e3 * float(np.mean(v)) for k, v in cpu.items()}
    med = {k: 1e3 * float(np.median(v)) for k, v in wall.items()}
    return {"ms": ms, "ms_cpu": ms_cpu, "ms_median": med, "n": len(wall["compiled"])}


def task_scene(task: str = "hold_and_wipe", seed: int = 0):
    """(G1Model, MjData) of a task's seeded scene at its initial state (the robot, props, table)."""
    from chip_vla.tasks.env import TaskEnv
    from chip_vla.tasks.registry import load_task

    env = TaskEnv(load_task(task))
    env.reset(seed)
    return env.g1, env.sim.d


def time_render(g1, n_pairs: int, d=None) -> dict:
    import mujoco

    from chip_vla.runtime.sim.render import StereoRenderer

    if d is None:
        d = mujoco.MjData(g1.model)
        d.qpos[:] = g1.home_qpos
        mujoco.mj_forward(g1.model, d)
    with StereoRenderer(g1) as r:
        for _ in range(3):
            r.stereo(d)
        t, c = time.perf_counter(), time.process_time()
        for _ in range(n_pairs):
            left, _right = r.stereo(d)
        dt, cpu = time.perf_counter() - t, time.process_time() - c
    return {"fps": n_pairs / dt, "fps_cpu": n_pairs / cpu, "size": list(left.shape),
            "faces": int(g1.model.mesh_facenum.sum())}
