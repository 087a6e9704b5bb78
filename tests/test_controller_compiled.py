"""The compiled controller step equals the Python reference (issue 15).

Control inputs are recorded from a scripted-expert trial of each task (TaskEnv + make_expert, the
task's own model and props) until the trial has shown contact, a large hand force, a 1/k switch and
(where the task walks) stepping, at least :data:`MIN_INPUTS` control steps; two fresh controllers on the
same model, one ``impl="python"`` and one ``impl="compiled"``, are reset alike and fed the same
sequence. Every MotorCommand field (q, dq, kp, kd, tau, the coupling blocks) and the diagnostics agree
within :data:`ATOL` + :data:`RTOL` |reference|: the kernels follow the reference operation by operation
but sum small products in their own order and solve the 6x6 systems by Cholesky instead of LAPACK's
LU, so they differ by rounding (measured: ~1e-13 relative, amplified up to ~1e-10 absolute through the
1e-10-regularised null-space projector near arm singularities and the 1/dt^2 of the reference rates).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chip_vla.runtime.control.controller import ControllerConfig, ModelBasedController
from chip_vla.runtime.control.types import ControlInput, Proprio
from chip_vla.runtime.sim.loop import SimControlLoop
from chip_vla.runtime.sim.physics import SimulationError
from chip_vla.tasks.env import TaskEnv
from chip_vla.tasks.policy import make_expert
from chip_vla.tasks.registry import load_task, task_ids

MIN_INPUTS = 200
MAX_ENV_STEPS = 500  # 25 s of a trial at most (contact and 1/k switches show up well before in every task)
ATOL, RTOL = 1e-9, 1e-9
FIELDS = ("q", "dq", "kp", "kd", "tau")


def _copy_input(cmd: ControlInput) -> ControlInput:
    return ControlInput(cmd.targets.copy(), np.array(cmd.compliance, float), np.array(cmd.hands, float),
                        dataclasses.replace(cmd.base))


def record_expert(task_id: str, seed: int = 0):
    """(env, [(ControlInput, Proprio)], events seen) from an expert trial of ``task_id``."""
    spec = load_task(task_id)
    env = TaskEnv(spec)
    obs = env.reset(seed)
    policy = make_expert(spec)
    policy.reset(env, seed)
    ctrl = env.loop.controller
    inner = ctrl.step
    rec: list[tuple[ControlInput, Proprio]] = []
    seen = {"contact": False, "large_force": False, "switch": False, "stepping": False}

    def recording_step(cmd, pr):
        if rec and np.any(np.abs(np.asarray(cmd.compliance) - rec[-1][0].compliance) > 1e-6):
            seen["switch"] = True
        rec.append((_copy_input(cmd), dataclasses.replace(pr, q=pr.q.copy(), dq=pr.dq.copy())))
        out = inner(cmd, pr)
        seen["stepping"] |= bool(ctrl.diag.planner.stepping)
        return out

    ctrl.step = recording_step
    for _ in range(MAX_ENV_STEPS):
        res = env.step(policy.select_action(obs))
        obs = res.obs
        seen["contact"] |= bool(env.last_contact.max() > 1.0)
        seen["large_force"] |= bool(env.last_contact.max() > 15.0)
        if res.done or (len(rec) >= MIN_INPUTS and all(seen.values())):
            break
    return env, rec, seen


def replay(env, rec, sync: bool = True):
    """Both implementations fed the recorded inputs; per step (python MotorCommand, compiled one, diags).

    sync: before every step the compiled controller takes the reference's state (IK, planner, rates,
    damper): each step is compared from identical states. Without it the two run free, and rounding
    differences are free to grow where the reference's own recurrence amplifies them.
    """
    pair = [ModelBasedController(env.g1, dataclasses.replace(env.loop.controller.cfg, impl=impl))
            for impl in ("python", "compiled")]
    for c in pair:
        c.reset(rec[0][1])
    out = []
    for cmd, pr in rec:
        if sync:
            pair[1]._compiled.sync_from(pair[0])
        ma = pair[0].step(cmd, pr)
        mb = pair[1].step(cmd, pr)
        out.append((ma, mb, pair[0].diag, pair[1].diag))
    return out


def _worst(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / (ATOL + RTOL |a|): <= 1 passes; NaN in the same places counts as equal."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return np.inf
    ok = ~np.isnan(a)
    return float(np.max(np.abs(a[ok] - b[ok]) / (ATOL + RTOL * np.abs(a[ok])), initial=0.0))


@pytest.fixture(scope="module", params=task_ids())
def recorded(request):
    env, rec, seen = record_expert(request.param)
    return request.param, env, rec, seen


def test_compiled_equals_python_on_an_expert_trial(recorded):
    task, env, rec, seen = recorded
    assert len(rec) >= MIN_INPUTS, (task, len(rec))
    assert seen["contact"] and seen["switch"], (task, seen)
    worst: dict[str, float] = {}
    raw: dict[str, float] = {}
    for ma, mb, da, db in replay(env, rec):
        for f in FIELDS:
            worst[f] = max(worst.get(f, 0.0), _worst(getattr(ma, f), getattr(mb, f)))
            raw[f] = max(raw.get(f, 0.0), float(np.max(np.abs(getattr(ma, f) - getattr(mb, f)))))
        for k in range(2):
            assert np.array_equal(ma.coupling[k][0], mb.coupling[k][0])
            for j, name in ((1, "C"), (2, "E")):
                worst[name] = max(worst.get(name, 0.0), _worst(ma.coupling[k][j], mb.coupling[k][j]))
        worst["q_ref"] = max(worst.get("q_ref", 0.0), _worst(da.q_ref, db.q_ref))
        assert np.array_equal(da.saturated, db.saturated) and np.array_equal(da.target_clipped, db.target_clipped)
        assert da.planner.stepping == db.planner.stepping and da.warnings == db.warnings
        np.testing.assert_allclose(da.planner.foot_pos_r, db.planner.foot_pos_r, rtol=RTOL, atol=ATOL)
    print(f"{task}: {len(rec)} inputs, events {seen}, max |python - compiled| {raw}")
    assert max(worst.values()) <= 1.0, (task, worst, raw)


@pytest.mark.slow
def test_free_running_compiled_stays_with_python_where_the_reference_is_contractive(recorded):
    """Unsynchronised, over the whole recording: equal within tolerance except while the reference IK
    amplifies rounding (a wrist target at or beyond the reach limit, its chain error > 1e-4), and back
    to equal by the end (measured on hold_and_wipe seed 0: 1e-16 -> 1e-4 rad in q_ref over steps
    620-700, where the right wrist target is saturated to the reach sphere, then back to 1e-16)."""
    task, env, rec, _seen = recorded
    pairs = replay(env, rec, sync=False)
    bad = [i for i, (ma, mb, da, db) in enumerate(pairs) if _worst(da.q_ref, db.q_ref) > 1.0]
    print(f"{task}: free-running, {len(bad)} of {len(pairs)} steps beyond tolerance in q_ref"
          + (f" (steps {bad[0]}-{bad[-1]})" if bad else ""))
    assert all(_worst(da.q_ref, db.q_ref) <= 1.0 for _ma, _mb, da, db in pairs[-50:]), "not back to equal"
    assert len(bad) <= len(pairs) // 10, (len(bad), len(pairs))


def _compare(pairs) -> tuple[float, dict]:
    worst: dict[str, float] = {}
    raw: dict[str, float] = {}
    for ma, mb, da, db in pairs:
        for f in FIELDS:
            worst[f] = max(worst.get(f, 0.0), _worst(getattr(ma, f), getattr(mb, f)))
            raw[f] = max(raw.get(f, 0.0), float(np.max(np.abs(getattr(ma, f) - getattr(mb, f)))))
        assert da.planner.stepping == db.planner.stepping
    return max(worst.values()), raw


def test_compiled_equals_python_while_stepping(g1):
    """Walking and turning (the planner's swing phases, the leg feed-forward on one foot), assist 'walk'."""
    from chip_vla.runtime.control.types import BaseCommand
    from chip_vla.runtime.sim.physics import BaseAssistConfig

    loop = SimControlLoop(g1, assist=BaseAssistConfig(mode="walk"), controller_config=ControllerConfig(impl="python"))
    loop.reset()
    hold = loop.hold_input()
    rec, stepping = [], 0
    for i in range(MIN_INPUTS + 100):
        base = BaseCommand(vx=0.3 if i < 150 else 0.0, yaw_rate=0.6 if i >= 150 else 0.0, height=hold.base.height)
        cmd = ControlInput(hold.targets, np.array([0.02, 0.0]) if i % 80 < 40 else np.zeros(2), hold.hands, base)
        rec.append((_copy_input(cmd), loop.sim.proprio()))
        loop.step(cmd)
        stepping += bool(loop.controller.diag.planner.stepping)
    assert stepping > 50, stepping

    class _Env:  # what replay() reads
        pass

    env = _Env()
    env.g1, env.loop = g1, loop
    worst, raw = _compare(replay(env, rec))
    print(f"stepping: {len(rec)} inputs ({stepping} stepping), max |python - compiled| {raw}")
    assert worst <= 1.0, raw


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def g1():
    from chip_vla.runtime.sim.g1 import build_model

    return build_model()


def _loops(g1):
    out = []
    for impl in ("python", "compiled"):
        loop = SimControlLoop(g1, controller_config=ControllerConfig(impl=impl))
        loop.reset()
        out.append(loop)
    return out


def test_nan_command_is_handled_like_the_reference(g1):
    loops = _loops(g1)
    hold = loops[0].hold_input()
    bad_t = hold.targets.copy()
    bad_t.pos[1, 0] = np.nan
    nan_cmd = ControlInput(bad_t, hold.compliance, hold.hands, hold.base)
    for lp in loops:  # nothing valid to hold yet
        with pytest.raises(ValueError, match="nothing valid to hold"):
            lp.controller.step(nan_cmd, lp.sim.proprio())
    cmds = [hold, nan_cmd, ControlInput(hold.targets, np.array([np.inf, 0.01]), hold.hands, hold.base), hold]
    pr = loops[0].sim.proprio()
    outs = [[lp.controller.step(c, pr) for c in cmds] for lp in loops]
    diags = [lp.controller.diag for lp in loops]
    for ma, mb in zip(*outs, strict=True):
        for f in FIELDS:
            assert _worst(getattr(ma, f), getattr(mb, f)) <= 1.0, f
    assert diags[0].warnings == diags[1].warnings
    # a rejected command holds the last valid targets: the same command as a repeat of it
    for lp in loops:
        lp.reset()
        a = lp.controller.step(hold, pr)
        b = lp.controller.step(nan_cmd, pr)
        assert "holding the last valid" in lp.controller.diag.warnings[0]
        np.testing.assert_allclose(b.q, a.q, atol=1e-12)


def test_nan_in_the_measured_state_is_handled_like_the_reference(g1):
    loops = _loops(g1)
    hold = loops[0].hold_input()
    pr = loops[0].sim.proprio()
    pr.dq[10] = np.nan
    ma = loops[0].controller.step(hold, pr)
    mb = loops[1].controller.step(hold, pr)
    for f in FIELDS:  # NaN in the same entries, the rest equal
        assert _worst(getattr(ma, f), getattr(mb, f)) <= 1.0, f
    assert np.isnan(ma.tau).any()
    for lp in loops:  # a blown-up state stops the trial in either implementation
        lp.sim.d.qvel[10] = np.nan
        with pytest.raises(SimulationError, match="diverged"):
            lp.step(hold)


def test_impl_is_validated():
    with pytest.raises(ValueError, match="impl must be one of"):
        ControllerConfig(impl="fortran")


def test_compiled_physics_coupling_equals_the_python_loop(g1):
    """G1Sim.step with the arm coupling in the numba kernel = the Python per-substep loop (same command)."""
    from chip_vla.runtime.sim.physics import G1Sim

    loop = SimControlLoop(g1, controller_config=ControllerConfig(impl="python"))
    loop.reset()
    cmd = loop.hold_input()
    cmd.targets.pos[1] += [0.05, 0.0, 0.05]  # a move: non-trivial coupling torques
    mc = loop.controller.step(cmd, loop.sim.proprio())
    assert np.abs(mc.coupling[0][1]).max() > 1.0
    sims = [G1Sim(g1, coupling_impl=impl) for impl in ("python", "compiled")]
    for s in sims:
        s.reset()
        s.d.qvel[g1.joint_dof] = 0.3  # moving joints: the coupling changes every substep
        s.apply(mc)
        s.step(10)
    np.testing.assert_allclose(sims[1].d.qpos, sims[0].d.qpos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sims[1].d.ctrl, sims[0].d.ctrl, rtol=1e-12, atol=1e-12)


def test_the_reference_path_is_selectable_per_episode():
    """``ControllerChoice(impl="python")`` (``--controller-impl python``) runs a task episode on the numpy
    reference controller and the sim's reference coupling loop, and says so in its name."""
    from chip_vla.runtime.control.factory import ControllerChoice, ControllerChoiceError

    with pytest.raises(ControllerChoiceError, match="--controller-impl must be one of compiled, python"):
        ControllerChoice(impl="fortran")
    spec = load_task("hold_and_wipe")
    envs = {}
    for impl in ("compiled", "python"):
        env = TaskEnv(spec, controller=ControllerChoice(impl=impl))
        obs = env.reset(0)
        expert = make_expert(spec)
        expert.reset(env, 0)
        for _ in range(10):
            obs = env.step(expert.select_action(obs)).obs
        envs[impl] = env
        assert env.loop.controller.cfg.impl == impl and env.sim.coupling_impl == impl
    assert ControllerChoice(impl="python").name == "model:python" and ControllerChoice().name == "model"
    # the two implementations agree to rounding over half a second of the closed loop
    np.testing.assert_allclose(envs["python"].d.qpos, envs["compiled"].d.qpos, atol=1e-6)
