"""Evaluate an exported CHIP policy through the runtime's learned-controller backend.

:class:`UpperBodySim` is the fixed-base upper body behind the runtime's interfaces: it gives a
:class:`~chip_vla.runtime.control.types.Proprio` (legs at SONIC's default, pelvis still) and applies a
:class:`~chip_vla.runtime.control.types.MotorCommand` (``tau = kp (q* - q) + kd (dq* - dq) + tau_ff``; the
model's motor channels hold SONIC's kp/kd, and a command with other gains is refused). The ONNX
policy runs inside :class:`~chip_vla.runtime.control.learned_controller.LearnedController`, so the
observation is built by the runtime, not by the training env.

Metrics (:class:`ChipMetrics`):

* ``track_pos_err_m`` / ``track_ori_err_rad`` — mean 3-point position [m] / orientation [rad] error
  against held-out reference clips (seeds the training library never drew), no force, after the first
  0.5 s, the **max over the commanded compliances** ``track_compliances`` (the paper's Tab. I local
  columns at 1/k = 0 / 0.02 / 0.05; ``track_by_compliance`` has each);
* ``compliance_slope`` — least-squares coefficient of the commanded ``(1/k) |f|`` in a linear fit of the
  steady wrist displacement along the force, ``d = slope (1/k)|f| + a |f| + b`` over every trial
  (1/k = 0 included), under **constant, step-onset** pushes along the root axes (training only used
  trapezoids in random directions), at held-out static poses; ``compliance_slope_rel_err = |slope - 1|``.
  The grid keeps only the **feasible** pushes, ``(1/k)|f| <= max_shift_m`` (0.15 m): beyond that the
  fixed-base arm runs into its reach and joint limits, and even the analytic Hooke oracle
  (:class:`~chip_vla.chip.oracle.HookeOracle`, measured in the same run) cannot follow.
  The ``a |f|`` term (``passive_compliance_m_per_n``, fitted only when the grid has several force
  magnitudes) is the yield every controller has regardless of the command (the stiffest mode is
  bounded); without it, a controller that yields 1.6 cm/N at every 1/k would get a spurious slope
  from the forces alone. ``compliance_intercept_m`` is ``b``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np

from chip_vla.chip.env import rotation_angles
from chip_vla.chip.oracle import HookeOracle
from chip_vla.chip.reference import ReferenceConfig, build_library
from chip_vla.chip.upper_body import UPPER, UpperBody, apply_wrist_forces, build_upper_body, three_point_root
from chip_vla.layout import NUM_JOINTS
from chip_vla.runtime.control.learned_controller import LearnedController, LearnedControllerConfig
from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio, ThreePoint

HELD_OUT_SEED = 1000  # reference seed for evaluation (training uses ReferenceConfig.seed = 0)


class Controller(Protocol):
    """What the bench drives: the LocalController subset it calls."""

    fault: str | None

    def reset(self, proprio: Proprio) -> None: ...

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand: ...


class UpperBodySim:
    """One fixed-base upper body, stepped at the learned controller's rate (4 x 5 ms)."""

    def __init__(self, ub: UpperBody | None = None, decimation: int = 4) -> None:
        self.ub = ub or build_upper_body()
        self.d = mujoco.MjData(self.ub.model)
        self.decimation = decimation
        self.forces = np.zeros((2, 3))  # world-frame wrist forces [N]
        self.leg_default = np.array(SONIC_DEFAULT_JOINT_POS)[:12]

    def reset(self, q_upper: np.ndarray) -> Proprio:
        mujoco.mj_resetData(self.ub.model, self.d)
        self.d.qpos[self.ub.qpos_adr] = q_upper
        mujoco.mj_forward(self.ub.model, self.d)
        self.forces[:] = 0.0
        return self.proprio()

    def proprio(self) -> Proprio:
        q = np.zeros(NUM_JOINTS)
        dq = np.zeros(NUM_JOINTS)
        q[:12] = self.leg_default
        q[UPPER] = self.d.qpos[self.ub.qpos_adr]
        dq[UPPER] = self.d.qvel[self.ub.dof_adr]
        return Proprio(q=q, dq=dq, base_pos=self.d.xpos[self.ub.root_body].copy(),
                       base_quat=self.d.xquat[self.ub.root_body].copy(), base_linvel=np.zeros(3),
                       base_angvel=np.zeros(3), time=float(self.d.time))

    def apply(self, cmd: MotorCommand) -> None:
        ub = self.ub
        if not (np.allclose(cmd.kp[UPPER], ub.kp) and np.allclose(cmd.kd[UPPER], ub.kd)):
            raise ValueError("UpperBodySim runs SONIC's gains only (the motor channels' kp/kd are fixed in the model)")
        self.d.ctrl[:] = ub.kp * cmd.q[UPPER] + ub.kd * cmd.dq[UPPER] + cmd.tau[UPPER]

    def step(self) -> None:
        apply_wrist_forces(self.ub, self.d, self.forces)
        mujoco.mj_step(self.ub.model, self.d, nstep=self.decimation)

    def three_point(self) -> tuple[np.ndarray, np.ndarray]:
        return three_point_root(self.ub, self.d)


def control_input(pos: np.ndarray, rot: np.ndarray, compliance: np.ndarray) -> ControlInput:
    return ControlInput(targets=ThreePoint(np.asarray(pos, float), np.asarray(rot, float)),
                        compliance=np.asarray(compliance, float), hands=np.zeros(2))


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation protocol."""

    track_clips: int = 8  # held-out reference clips
    track_s: float = 10.0  # [s]
    track_compliances: tuple[float, ...] = (0.0, 0.02, 0.05)  # 1/k commanded while tracking (no force) [m/N]
    poses: int = 4  # held-out static poses for pushes
    compliances: tuple[float, ...] = (0.0, 0.005, 0.01, 0.02, 0.05)  # 1/k [m/N]
    forces_n: tuple[float, ...] = (2.5, 5.0, 10.0)  # push magnitudes [N]
    max_shift_m: float = 0.15  # keep only pushes with (1/k)|f| <= this [m] (the feasible grid)
    axes: tuple[int, ...] = (0, 1, 2)  # root-frame push axes, both signs
    hands: tuple[int, ...] = (0, 1)
    settle_s: float = 1.0
    push_s: float = 2.0
    avg_s: float = 0.5  # averaging window at the end of settle / push [s]


def quick_config() -> EvalConfig:
    return EvalConfig(track_clips=3, track_s=6.0, poses=2)


def push_grid(cfg: EvalConfig) -> list[tuple[float, float]]:
    """The feasible (1/k, |f|) pairs of the grid: ``(1/k)|f| <= max_shift_m``."""
    return [(c, f) for c in cfg.compliances for f in cfg.forces_n if c * f <= cfg.max_shift_m + 1e-12]


@dataclass
class ChipMetrics:
    track_pos_err_m: float  # max over track_compliances [m]
    track_ori_err_rad: float  # max over track_compliances [rad]
    compliance_slope: float
    compliance_slope_rel_err: float
    compliance_intercept_m: float  # displacement explained neither by the command nor by |f| [m]
    passive_compliance_m_per_n: float  # yield per newton independent of the command (nan: one |f| only)
    stiff_disp_m: float  # mean displacement along a 10 N push at 1/k = 0 [m]
    n_push_trials: int
    track_by_compliance: dict[str, list[float]] = field(default_factory=dict)  # "1/k" -> [pos m, ori rad]
    pushes: list[dict] = field(default_factory=list)

    def to_dict(self, prefix: str = "") -> dict:
        d = asdict(self)
        d.pop("pushes")
        d.pop("track_by_compliance")
        def clean(v):  # JSON has no NaN: null
            return (None if np.isnan(v) else round(v, 6 if abs(v) < 0.01 else 4)) if isinstance(v, float) else v

        return {prefix + k: clean(v) for k, v in d.items()}


def _run(ctrl: Controller, sim: UpperBodySim, cmd: ControlInput, steps: int) -> np.ndarray:
    """Run ``steps`` policy steps; return the measured 3-point positions (steps, 3, 3)."""
    out = np.empty((steps, 3, 3))
    for k in range(steps):
        sim.apply(ctrl.step(cmd, sim.proprio()))
        sim.step()
        out[k] = sim.three_point()[0]
    if ctrl.fault is not None:
        raise RuntimeError(ctrl.fault)
    return out


def tracking_error(ctrl: Controller, sim: UpperBodySim, cfg: EvalConfig, compliance: float = 0.0
                   ) -> tuple[float, float]:
    """Mean 3-point (position [m], orientation [rad]) error on the held-out clips, both hands at ``compliance``."""
    lib = build_library(sim.ub, ReferenceConfig(num_clips=cfg.track_clips, clip_s=cfg.track_s, seed=HELD_OUT_SEED))
    errs, oris = [], []
    skip = int(round(0.5 / lib.dt))
    for c in range(cfg.track_clips):
        ctrl.reset(sim.reset(lib.q[c, 0]))
        for k in range(lib.num_frames - 1):
            cmd = control_input(lib.pos[c, k + 1], lib.rot[c, k + 1], np.full(2, compliance))
            p = _run(ctrl, sim, cmd, 1)[0]
            if k + 1 >= skip:
                errs.append(np.linalg.norm(p - lib.pos[c, k + 1], axis=-1).mean())
                oris.append(rotation_angles(sim.three_point()[1], lib.rot[c, k + 1]).mean())
    return float(np.mean(errs)), float(np.mean(oris))


def push_trials(ctrl: Controller, sim: UpperBodySim, cfg: EvalConfig) -> list[dict]:
    lib = build_library(sim.ub, ReferenceConfig(num_clips=cfg.poses, clip_s=1.0, seed=HELD_OUT_SEED + 1))
    dt = lib.dt
    n_settle, n_push, n_avg = (int(round(x / dt)) for x in (cfg.settle_s, cfg.push_s, cfg.avg_s))
    out = []
    for pose in range(cfg.poses):
        q0, pos, rot = lib.q[pose, 0], lib.pos[pose, 0], lib.rot[pose, 0]
        for hand in cfg.hands:
            for c, f in push_grid(cfg):
                for ax in cfg.axes:
                    for sgn in (1.0, -1.0):
                        comp = np.zeros(2)
                        comp[hand] = c
                        cmd = control_input(pos, rot, comp)
                        ctrl.reset(sim.reset(q0))
                        x0 = _run(ctrl, sim, cmd, n_settle)[-n_avg:, 1 + hand].mean(0)
                        direction = np.zeros(3)
                        direction[ax] = sgn
                        R = sim.d.xmat[sim.ub.root_body].reshape(3, 3)
                        sim.forces[hand] = R @ (f * direction)  # root-frame push -> world
                        x1 = _run(ctrl, sim, cmd, n_push)[-n_avg:, 1 + hand].mean(0)
                        sim.forces[:] = 0.0
                        out.append({"pose": pose, "hand": hand, "compliance": c, "force_n": f, "axis": ax,
                                    "sign": sgn, "disp_along_m": float((x1 - x0) @ direction),
                                    "pred_m": c * f})
    return out


def evaluate_controller(ctrl: Controller, sim: UpperBodySim, cfg: EvalConfig | None = None) -> ChipMetrics:
    """Tracking (at each ``track_compliances``) and the Hooke slope of one controller on ``sim``."""
    cfg = cfg or EvalConfig()
    track = {f"{c:g}": list(tracking_error(ctrl, sim, cfg, c)) for c in cfg.track_compliances}
    pushes = push_trials(ctrl, sim, cfg)
    slope, passive, intercept = fit_compliance(pushes)
    stiff = [p["disp_along_m"] for p in pushes if p["compliance"] == 0 and p["force_n"] == 10.0]
    return ChipMetrics(max(v[0] for v in track.values()), max(v[1] for v in track.values()), slope,
                       abs(slope - 1.0), intercept, passive, float(np.mean(stiff)) if stiff else float("nan"),
                       len(pushes), track, pushes)


def evaluate_onnx(onnx_path: str | Path, cfg: EvalConfig | None = None) -> ChipMetrics:
    """The metrics of one ONNX policy, run through :class:`LearnedController`."""
    sim = UpperBodySim()
    ctrl = LearnedController(onnx_path, LearnedControllerConfig(control_dt=sim.ub.model.opt.timestep * sim.decimation))
    return evaluate_controller(ctrl, sim, cfg)


def evaluate_oracle(cfg: EvalConfig | None = None) -> ChipMetrics:
    """The same metrics for the analytic Hooke oracle (true force; the ceiling of this action space)."""
    sim = UpperBodySim()
    return evaluate_controller(HookeOracle(sim.ub, lambda: sim.forces, sim.ub.model.opt.timestep * sim.decimation),
                               sim, cfg)


def fit_compliance(pushes: list[dict]) -> tuple[float, float, float]:
    """(slope on (1/k)|f|, passive yield per newton (nan with one |f|), intercept) by least squares."""
    x = np.array([p["pred_m"] for p in pushes])
    f = np.array([p["force_n"] for p in pushes])
    y = np.array([p["disp_along_m"] for p in pushes])
    several = len(np.unique(f)) > 1
    cols = [x, f, np.ones_like(x)] if several else [x, np.ones_like(x)]
    coef = np.linalg.lstsq(np.stack(cols, 1), y, rcond=None)[0]
    return float(coef[0]), float(coef[1]) if several else float("nan"), float(coef[-1])
