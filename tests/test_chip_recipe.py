"""CHIP recipe maths: the hindsight goal (sign, frame), the trapezoid force schedule, compliance sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chip_vla.chip.hindsight import hindsight_goal, target_damper
from chip_vla.chip.perturbation import (
    ComplianceConfig,
    ForceSchedule,
    ForceScheduleConfig,
    displacement_curriculum,
    paper_force_config,
    sample_compliance,
    trapezoid,
)


# ----------------------------------------------------------------------------- hindsight goal
def test_hindsight_goal_moves_against_the_force():
    g = np.array([0.3, 0.2, 0.1])
    f = np.array([10.0, 0.0, 0.0])  # pushes +x
    out = hindsight_goal(g, f, np.array(0.01), np.eye(3))
    np.testing.assert_allclose(out, [0.3 - 0.1, 0.2, 0.1])  # g - (1/k) f: the anchor sits behind the hand


def test_hindsight_goal_is_in_the_root_frame():
    # pelvis yawed +90 deg: its x axis is world +y, its y axis world -x
    R = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    f_world = np.array([20.0, 0.0, 0.0])  # world +x = root -y
    out = hindsight_goal(np.zeros(3), f_world, np.array(0.02), R)
    np.testing.assert_allclose(out, [0.0, 0.4, 0.0], atol=1e-12)  # -(0.02) * (0, -20, 0)


def test_hindsight_goal_batched_and_inverse():
    rng = np.random.default_rng(0)
    R = Rotation.random(6, random_state=1).as_matrix()[:, None].repeat(2, 1)  # (6, 2, 3, 3)
    g, f, c = rng.normal(size=(6, 2, 3)), rng.normal(size=(6, 2, 3)) * 30, rng.uniform(0, 0.05, (6, 2))
    out = hindsight_goal(g, f, c, R)
    # Hooke: anchor + c * (force in root frame) is the reference again
    f_root = np.einsum("ehji,ehj->ehi", R, f)
    np.testing.assert_allclose(out + c[..., None] * f_root, g, atol=1e-12)
    np.testing.assert_allclose(hindsight_goal(g, f, np.zeros((6, 2)), R), g)  # stiff: the goal is the reference


def test_target_damper():
    g = target_damper(np.zeros(3), np.ones(3), 0.25)
    np.testing.assert_allclose(g, 0.25)
    np.testing.assert_allclose(target_damper(np.zeros(3), np.ones(3), 0.0), 0.0)  # off
    with pytest.raises(ValueError, match="alpha"):
        target_damper(np.zeros(3), np.ones(3), 1.5)


# ----------------------------------------------------------------------------- force schedule
def test_trapezoid_profile():
    p = np.array([-0.1, 0.0, 0.125, 0.25, 0.5, 0.75, 0.875, 1.0, 1.1])
    np.testing.assert_allclose(trapezoid(p, 0.25), [0, 0, 0.5, 1, 1, 1, 0.5, 0, 0])


def test_force_schedule_ranges_and_profile():
    cfg = paper_force_config()  # F ~ U(0, 40) N
    sched = ForceSchedule(cfg, num_envs=200, num_hands=2, seed=3)
    dt, steps = 0.02, 1000
    forces = np.empty((steps, 200, 2, 3))
    peaks, durs = [], []
    for k in range(steps):
        forces[k], started = sched.step(dt)
        peaks += list(sched.peak[started])
        durs += list(sched.duration[started])
    peaks, durs = np.array(peaks), np.array(durs)
    mag = np.linalg.norm(forces, axis=-1)
    assert mag.max() <= cfg.max_force_n + 1e-9
    assert peaks.min() >= 0 and peaks.max() <= 40.0 and peaks.mean() == pytest.approx(20.0, abs=1.5)
    assert durs.min() >= 1.0 and durs.max() <= 3.0 and durs.mean() == pytest.approx(2.0, abs=0.1)
    assert 0.2 < (mag > 0).mean() < 0.9  # hands rest between perturbations
    # one hand's trace: the direction is fixed within a perturbation and the magnitude is peak * trapezoid
    trace, m = forces[:, 0, 0], mag[:, 0, 0]
    on = np.flatnonzero(m > 0)
    seg = on[: np.argmax(np.diff(on) > 1)] if np.any(np.diff(on) > 1) else on
    dirs = trace[seg] / m[seg, None]
    np.testing.assert_allclose(dirs, dirs[0][None].repeat(len(seg), 0), atol=1e-9)
    assert m[seg].argmax() not in (0, len(seg) - 1)  # rises, then falls
    assert np.all(np.diff(m[seg][: len(seg) // 5]) >= -1e-9)  # monotone ramp up


def test_displacement_schedule_respects_the_cap():
    """Peak from a drawn displacement: (1/k)|f| never exceeds d_max, also after the curriculum moves it."""
    cfg = ForceScheduleConfig(max_force_n=20.0, peak_mode="displacement", max_displacement_m=0.05)
    comp = ComplianceConfig(p_stiff=0.3, p_compliant=0.1)
    s = ForceSchedule(cfg, num_envs=300, num_hands=2, seed=4, compliance_cfg=comp)
    shift_max, stiff_peaks, starts = 0.0, [], 0
    for k in range(1500):
        if k == 700:
            s.set_max_displacement(displacement_curriculum(1.0, 0.05, 0.12))  # the curriculum's end: 0.12 m
        f, started = s.step(0.02)
        starts += int(started.sum())
        cap = s.max_displacement
        shift = s.compliance * np.linalg.norm(f, axis=-1)  # (E, H) goal shift of the force acting now [m]
        if k < 700:
            assert shift.max() <= 0.05 + 1e-9
        assert shift.max() <= cap + 1e-9
        new = started & (s.compliance > 0)
        assert np.all(s.peak[new] * s.compliance[new] <= cap + 1e-9)
        assert np.all(s.peak[started] <= 20.0 + 1e-9)
        stiff_peaks += list(s.peak[started & (s.compliance == 0)])
        if k >= 1000:
            shift_max = max(shift_max, shift.max())
    assert starts > 1000
    assert shift_max > 0.1  # the new cap is reached, not just respected
    assert np.mean(stiff_peaks) == pytest.approx(10.0, abs=1.0)  # 1/k = 0: F ~ U(0, 20) N
    assert displacement_curriculum(0.5, 0.05, 0.15) == pytest.approx(0.10)
    with pytest.raises(ValueError, match="d_max"):
        s.set_max_displacement(-0.1)


def test_force_schedule_disabled_is_zero():
    s = ForceSchedule(ForceScheduleConfig(), 4, seed=0, enabled=False)
    f, started = s.step(0.02)
    assert not f.any() and not started.any()


def test_force_schedule_config_validation():
    with pytest.raises(ValueError, match="ramp_fraction"):
        ForceScheduleConfig(ramp_fraction=0.7)
    with pytest.raises(ValueError, match="durations"):
        ForceScheduleConfig(min_duration_s=3.0, max_duration_s=1.0)


# ----------------------------------------------------------------------------- compliance sampling
def test_compliance_sampling_oversamples_the_modes():
    cfg = ComplianceConfig(max_compliance=0.05, p_stiff=0.25, p_compliant=0.25)
    c = sample_compliance(np.random.default_rng(0), (40000,), cfg)
    assert c.min() == 0.0 and c.max() == 0.05
    assert (c == 0).mean() == pytest.approx(0.25, abs=0.01)
    assert (c == 0.05).mean() == pytest.approx(0.25, abs=0.01)
    mid = c[(c > 0) & (c < 0.05)]
    assert mid.mean() == pytest.approx(0.025, abs=0.001)  # the rest uniform in between
    with pytest.raises(ValueError, match="p_stiff"):
        ComplianceConfig(p_stiff=0.7, p_compliant=0.5)


def test_compliance_log_uniform():
    cfg = ComplianceConfig(p_stiff=0.2, p_compliant=0.0, distribution="log_uniform", min_log=0.002)
    c = sample_compliance(np.random.default_rng(1), (40000,), cfg)
    rest = c[c > 0]
    assert (c == 0).mean() == pytest.approx(0.2, abs=0.01)
    assert rest.min() >= 0.002 and rest.max() <= 0.05
    # uniform in log: the median is the geometric mean of the ends
    assert np.median(rest) == pytest.approx(np.sqrt(0.002 * 0.05), rel=0.05)
    with pytest.raises(ValueError, match="distribution"):
        ComplianceConfig(distribution="gamma")


def test_compliance_fit_separates_command_from_passive_yield():
    from chip_vla.chip.evaluate import fit_compliance

    pushes = [{"pred_m": c * f, "force_n": f, "disp_along_m": 0.9 * c * f + 0.004 * f + 0.01}
              for c in (0.0, 0.005, 0.01, 0.02) for f in (5.0, 10.0)]
    slope, passive, b = fit_compliance(pushes)
    assert slope == pytest.approx(0.9) and passive == pytest.approx(0.004) and b == pytest.approx(0.01, abs=1e-12)
    # a controller that ignores the command: slope 0 although its yield grows with |f|
    pushes = [dict(p, disp_along_m=0.016 * p["force_n"]) for p in pushes]
    assert fit_compliance(pushes)[0] == pytest.approx(0.0, abs=1e-12)
