"""Measured experiments on the simulated G1 + compliant controller (used by tests, bench and demo).

* :func:`push_trial` / :func:`hooke_sweep` — Hooke's law: constant force at a wrist site
  (``mj_applyFT``), steady-state displacement in the root frame (mean of the last second);
* :func:`switch_trial` — online 1/k switching during a push;
* :func:`tracking_trial` — smooth random 3-point trajectories, no external force;
* :func:`stand_trial`, :func:`squat_trial`, :func:`locomotion_trial` — balance and the planner.

Every result names the assists that were on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from chip_vla.rotations import rotation_angle
from chip_vla.runtime.control.kinematics import ARMS, JointLimits
from chip_vla.runtime.control.locomotion import yaw_of
from chip_vla.runtime.control.types import BaseCommand, ControlInput, ThreePoint
from chip_vla.runtime.g1 import G1Model, build_model
from chip_vla.runtime.sim.loop import SimControlLoop
from chip_vla.runtime.sim.physics import BaseAssistConfig

HANDS = ("left", "right")
# test pose with free space on every side of both wrists (root frame) [m]
PUSH_POSE = np.array([[0.25, 0.17, 0.12], [0.25, -0.17, 0.12]])


def make_loop(g1: G1Model | None = None, assist: str = "off") -> SimControlLoop:
    loop = SimControlLoop(g1 or build_model(), assist=BaseAssistConfig(mode=assist))  # type: ignore[arg-type]
    loop.reset()
    return loop


def run_for(loop: SimControlLoop, cmd: ControlInput, seconds: float, record: bool = False) -> np.ndarray:
    """Step ``seconds``; returns the measured 3-point positions (n, 3, 3) when ``record``."""
    n = int(round(seconds / loop.control_dt))
    out = []
    for _ in range(n):
        loop.step(cmd)
        if record:
            out.append(loop.sim.three_point_r()[0])
    return np.array(out)


def move_to(loop: SimControlLoop, wrist_pos: np.ndarray, seconds: float = 1.5,
            compliance: np.ndarray | None = None, free_orientation: bool = True) -> ControlInput:
    """Move the wrists smoothly (min-jerk) to ``wrist_pos`` (2, 3); returns the holding command.

    free_orientation: let the reference IK choose the wrist orientation (position-only IK with the
        null-space posture) during the move, then hold the reached pose — a reachable target away
        from the wrist joint limits. Only for a controller with a reference IK (the model-based one); any
        other :class:`LocalController` keeps the start orientation.
    """
    import dataclasses

    ik = getattr(loop.controller, "ik", None)
    free_orientation = free_orientation and ik is not None
    ik_cfg = ik.cfg if ik is not None else None
    if free_orientation:
        ik.cfg = dataclasses.replace(ik_cfg, wrist_rot_weight=0.0)
    base = loop.hold_input()
    start = base.targets
    goal = start.copy()
    goal.pos[1:3] = wrist_pos
    comp = np.zeros(2) if compliance is None else np.asarray(compliance, float)
    n = int(round(seconds / loop.control_dt))
    for i in range(1, n + 1):
        s = i / n
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
        t = start.copy()
        t.pos = (1 - s) * start.pos + s * goal.pos
        loop.step(ControlInput(t, comp, np.zeros(2), base.base))
    if free_orientation:
        for _ in range(int(round(0.3 / loop.control_dt))):
            loop.step(ControlInput(goal, comp, np.zeros(2), base.base))
        ik.cfg = ik_cfg
        reached = loop.controller.current_targets()
        goal.rot[1:3] = reached.rot[1:3]
    return ControlInput(goal, comp, np.zeros(2), base.base)


@dataclass
class PushResult:
    hand: str
    compliance: float  # 1/k [m/N]
    force: list[float]  # world/root-frame force [N]
    displacement: list[float]  # steady-state displacement, root frame [m]
    predicted: list[float]  # c * f [m]
    along: float  # displacement along the force direction [m]
    rel_err: float | None  # |along - c|f|| / (c|f|) (None for c = 0)
    excluded: str | None  # the law failed here AND a measured physical reason explains it (see `note`)
    head_pos_err: float  # [m]
    head_rot_err: float  # [rad]
    saturated_steps: int
    assists: dict = field(default_factory=dict)
    note: str | None = None  # measured condition at the end of the push (joint limit, singularity, wobble)


REL_TOL = 0.15  # Hooke's law tolerance
STIFF_TOL_M = 0.01  # stiff-mode displacement tolerance


def _limit_reason(loop: SimControlLoop, hand: int, margin: float = 0.05, min_sv: float = 0.05) -> str | None:
    """Why the arm cannot show the law at its current configuration (joint limit, singularity)."""
    import mujoco

    lim = JointLimits.of(loop.g1, margin=0.0)
    q = loop.sim.proprio().q
    cols = ARMS[hand]
    near = [(i, q[i]) for i in cols if q[i] < lim.lower[i] + margin or q[i] > lim.upper[i] - margin]
    if near:
        from chip_vla.layout import JOINT_NAMES

        return "joint limit: " + ", ".join(f"{JOINT_NAMES[i]}={v:.2f}" for i, v in near)
    m, d = loop.g1.model, loop.sim.d
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, loop.g1.site(("left_wrist", "right_wrist")[hand]))
    dof = loop.g1.joint_dof[cols]
    sv = np.linalg.svd(np.vstack([jp[:, dof], jr[:, dof]]), compute_uv=False)
    if sv[-1] < min_sv:
        return f"arm near a kinematic singularity (smallest Jacobian singular value {sv[-1]:.3f} < {min_sv})"
    return None


def push_trial(loop: SimControlLoop, hold: ControlInput, hand: int, compliance: float, force: np.ndarray,
               settle_s: float = 1.5, push_s: float = 2.5, avg_s: float = 1.0) -> PushResult:
    """Push one wrist with a constant world-frame ``force`` and measure the steady displacement."""
    comp = hold.compliance.copy()
    comp[hand] = compliance
    cmd = ControlInput(hold.targets, comp, hold.hands, hold.base)
    tr = run_for(loop, cmd, settle_s, record=True)
    navg = max(1, int(round(avg_s / loop.control_dt)))
    x0 = tr[-navg:].mean(0)
    sat0 = loop.stats.saturated_steps
    loop.sim.external_force[hand] = force
    tr = run_for(loop, cmd, push_s, record=True)
    x1 = tr[-navg:].mean(0)
    reason = _limit_reason(loop, hand)
    wobble = float(np.linalg.norm(tr[-navg:, 1 + hand].std(0)))
    if reason is None and wobble > 0.005:
        reason = f"no steady state (position std {wobble * 100:.1f} cm over the last {avg_s:.1f} s)"
    _, rot = loop.sim.three_point_r()
    head_rot = float(rotation_angle(rot[0], hold.targets.rot[0]))
    head_pos = float(np.linalg.norm(tr[-navg:, 0].mean(0) - hold.targets.pos[0]))
    loop.sim.external_force[hand] = 0.0
    disp = x1[1 + hand] - x0[1 + hand]
    # displacement in the root frame; the force is world-frame: rotate it into the root frame
    R = loop.sim.d.xmat[loop.g1.root_body].reshape(3, 3)
    f_r = R.T @ force
    fn = float(np.linalg.norm(f_r))
    along = float(disp @ f_r / fn) if fn > 0 else 0.0
    pred = compliance * f_r
    rel = abs(along - compliance * fn) / (compliance * fn) if compliance > 0 and fn > 0 else None
    failed = (rel > REL_TOL) if rel is not None else (float(np.linalg.norm(disp)) > STIFF_TOL_M)
    return PushResult(HANDS[hand], compliance, f_r.tolist(), disp.tolist(), pred.tolist(), along, rel,
                      reason if failed else None, head_pos, head_rot, loop.stats.saturated_steps - sat0,
                      dict(loop.sim.assists), reason)


def hooke_sweep(compliances=(0.0, 0.01, 0.02, 0.05), forces=(2.0, 5.0, 10.0, 20.0), axes=(0, 1, 2),
                signs=(1, -1), hands=(1,), max_pred_disp: float = 0.1, assist: str = "hold",
                g1: G1Model | None = None, progress=None) -> list[PushResult]:
    """Every (hand, 1/k, force, direction) whose predicted displacement is <= ``max_pred_disp``."""
    loop = make_loop(g1, assist)
    hold = move_to(loop, PUSH_POSE)
    out = []
    for c in compliances:
        for f in forces:
            if c * f > max_pred_disp + 1e-9:
                continue
            for hand in hands:
                for ax in axes:
                    for sg in signs:
                        F = np.zeros(3)
                        F[ax] = sg * f
                        out.append(push_trial(loop, hold, hand, c, F))
                        run_for(loop, hold, 1.0)  # recover
                        if progress:
                            progress(out[-1])
    return out


@dataclass
class SwitchResult:
    settle_s: float | None  # time after the switch until the wrist is within tol of its target [s]
    disp_before: float  # displacement at 1/k_from under the push [m]
    tol: float


def switch_trial(g1: G1Model | None = None, c_from: float = 0.05, c_to: float = 0.0, force: float = 2.0,
                 tol: float = 0.01, assist: str = "hold") -> SwitchResult:
    """1/k c_from -> c_to during a constant push along +x at the right wrist."""
    loop = make_loop(g1, assist)
    hold = move_to(loop, PUSH_POSE)
    cmd = ControlInput(hold.targets, np.array([0.0, c_from]), hold.hands, hold.base)
    run_for(loop, cmd, 1.0)
    loop.sim.external_force[1] = [force, 0.0, 0.0]
    tr = run_for(loop, cmd, 3.0, record=True)
    before = float(np.linalg.norm(tr[-1, 2] - hold.targets.pos[2]))
    cmd2 = ControlInput(hold.targets, np.array([0.0, c_to]), hold.hands, hold.base)
    tr = run_for(loop, cmd2, 2.0, record=True)
    err = np.linalg.norm(tr[:, 2] - hold.targets.pos[2], axis=1)
    inside = err <= tol
    settle = None
    for i in range(len(err)):
        if inside[i:].all():
            settle = (i + 1) * loop.control_dt
            break
    return SwitchResult(settle, before, tol)


def smooth_targets(rng: np.random.Generator, t: np.ndarray, nominal: ThreePoint, pos_amp: float = 0.07,
                   rot_amp: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Seeded sum-of-sines 3-point trajectory around ``nominal``: pos (T, 3, 3), rot (T, 3, 3, 3)."""
    from chip_vla.rotations import axis_angle_to_matrix

    T = len(t)
    pos = np.repeat(nominal.pos[None], T, 0).copy()
    rot = np.repeat(nominal.rot[None], T, 0).copy()
    for p in range(3):
        amp_p = pos_amp * (0.3 if p == 0 else 1.0)
        amp_r = rot_amp * (0.6 if p == 0 else 1.0)
        for comp_i in range(2):
            f = rng.uniform(0.08, 0.3, size=(2, 3))
            ph = rng.uniform(0, 2 * np.pi, size=(2, 3))
            a = rng.uniform(0.3, 1.0, size=(2, 3))
            s = np.sin(2 * np.pi * f[:, None, :] * t[None, :, None] + ph[:, None, :]) * a[:, None, :]  # (2,T,3)
            ramp = np.clip(t / 1.0, 0, 1)[:, None]
            if comp_i == 0:
                pos[:, p] += amp_p * s[0] * ramp
            else:
                rv = amp_r * s[1] * ramp
                rot[:, p] = axis_angle_to_matrix(rv) @ nominal.rot[p]
    return pos, rot


@dataclass
class TrackingResult:
    compliance: float
    pos_err_m: float  # mean wrist position error over both wrists and all steps
    rot_err_rad: float  # mean wrist orientation error
    head_pos_err_m: float
    head_rot_err_rad: float
    n_trajectories: int
    fell: int
    assists: dict = field(default_factory=dict)


def tracking_trial(compliance: float, seeds=range(20), duration_s: float = 10.0, g1: G1Model | None = None,
                   assist: str = "off") -> TrackingResult:
    """Mean tracking errors of smooth random 3-point trajectories at one 1/k (both hands)."""
    g1 = g1 or build_model()
    pe, re_, hpe, hre, fell = [], [], [], [], 0
    assists: dict = {}
    for seed in seeds:
        loop = make_loop(g1, assist)
        hold = move_to(loop, PUSH_POSE + np.array([[-0.03, 0.0, -0.05], [-0.03, 0.0, -0.05]]), 1.0,
                       np.full(2, compliance))
        rng = np.random.default_rng(seed)
        dt = loop.control_dt
        t = np.arange(0, duration_s, dt)
        pos, rot = smooth_targets(rng, t, hold.targets)
        for i in range(len(t)):
            cmd = ControlInput(ThreePoint(pos[i], rot[i]), np.full(2, compliance), np.zeros(2), hold.base)
            loop.step(cmd)
            if t[i] < 1.0:
                continue
            mp, mr = loop.sim.three_point_r()
            pe.append(np.linalg.norm(mp[1:] - pos[i, 1:], axis=1).mean())
            re_.append(rotation_angle(mr[1:], rot[i, 1:]).mean())
            hpe.append(np.linalg.norm(mp[0] - pos[i, 0]))
            hre.append(float(rotation_angle(mr[0], rot[i, 0])))
        fell += int(loop.sim.pelvis_height() < 0.5)
        assists = dict(loop.sim.assists)
    return TrackingResult(compliance, float(np.mean(pe)), float(np.mean(re_)), float(np.mean(hpe)),
                          float(np.mean(hre)), len(list(seeds)), fell, assists)


def fallen(loop: SimControlLoop) -> bool:
    R = loop.sim.d.xmat[loop.g1.root_body].reshape(3, 3)
    return loop.sim.pelvis_height() < 0.35 or R[2, 2] < np.cos(np.deg2rad(50))


@dataclass
class BalanceResult:
    name: str
    fell: bool
    min_height_m: float
    final_height_m: float
    yaw_change_rad: float
    distance_m: float
    duration_s: float
    assists: dict = field(default_factory=dict)


def stand_trial(duration_s: float = 60.0, seed: int = 0, g1: G1Model | None = None) -> BalanceResult:
    """Stand with random smooth arm motion, assist off."""
    loop = make_loop(g1, "off")
    hold = loop.hold_input()
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration_s, loop.control_dt)
    pos, rot = smooth_targets(rng, t, ThreePoint(
        np.vstack([hold.targets.pos[0], PUSH_POSE - np.array([0.05, 0, 0.08])]), hold.targets.rot), 0.08, 0.3)
    # ramp from the hold pose to the trajectory
    ramp = np.clip(t / 1.5, 0, 1)[:, None, None]
    pos = (1 - ramp) * hold.targets.pos[None] + ramp * pos
    hmin = 10.0
    fell = False
    for i in range(len(t)):
        loop.step(ControlInput(ThreePoint(pos[i], rot[i]), np.full(2, 0.02), np.zeros(2), hold.base))
        hmin = min(hmin, loop.sim.pelvis_height())
        if fallen(loop):
            fell = True
            break
    return BalanceResult("stand", fell, hmin, loop.sim.pelvis_height(), 0.0, 0.0, loop.sim.time,
                         dict(loop.sim.assists))


def squat_trial(low: float = 0.50, g1: G1Model | None = None) -> BalanceResult:
    """Squat to pelvis height ``low`` and back up, assist off."""
    loop = make_loop(g1, "off")
    hold = loop.hold_input()
    h0 = hold.base.height
    hmin, fell = 10.0, False
    for h, secs in ((low, 3.5), (low, 1.5), (h0, 3.0), (h0, 1.0)):
        cmd = ControlInput(hold.targets, np.zeros(2), np.zeros(2), BaseCommand(height=h))
        for _ in range(int(secs / loop.control_dt)):
            loop.step(cmd)
            hmin = min(hmin, loop.sim.pelvis_height())
            fell = fell or fallen(loop)
    return BalanceResult("squat", fell, hmin, loop.sim.pelvis_height(), 0.0, 0.0, loop.sim.time,
                         dict(loop.sim.assists))


def locomotion_trial(kind: str = "turn", assist: str = "walk", g1: G1Model | None = None) -> BalanceResult:
    """``turn``: 90 deg in place; ``walk``: 1 m forward."""
    loop = make_loop(g1, assist)
    hold = loop.hold_input()
    R0 = loop.sim.d.xmat[loop.g1.root_body].reshape(3, 3).copy()
    p0 = loop.sim.d.xpos[loop.g1.root_body].copy()
    if kind == "turn":
        base, secs = BaseCommand(yaw_rate=0.5, height=hold.base.height), np.pi / 2 / 0.5 + 0.2
    elif kind == "walk":
        base, secs = BaseCommand(vx=0.25, height=hold.base.height), 1.0 / 0.25
    else:
        raise ValueError(f"unknown locomotion trial {kind!r}; trials are: turn, walk")
    hmin, fell = 10.0, False
    for b, s in ((base, secs), (BaseCommand(height=hold.base.height), 4.0)):
        cmd = ControlInput(hold.targets, np.zeros(2), np.zeros(2), b)
        for _ in range(int(round(s / loop.control_dt))):
            loop.step(cmd)
            hmin = min(hmin, loop.sim.pelvis_height())
            fell = fell or fallen(loop)
    R1 = loop.sim.d.xmat[loop.g1.root_body].reshape(3, 3)
    p1 = loop.sim.d.xpos[loop.g1.root_body]
    return BalanceResult(kind, fell, hmin, loop.sim.pelvis_height(), float(yaw_of(R1) - yaw_of(R0)),
                         float(np.linalg.norm((p1 - p0)[:2])), loop.sim.time, {"base_assist": assist})


def to_dict(x) -> dict:
    return asdict(x)
