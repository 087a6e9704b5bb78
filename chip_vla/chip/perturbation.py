"""End-effector force perturbations and compliance commands (CHIP appendix, "Force perturbation").

Force schedule, per end-effector and independently per environment: a perturbation has a peak
magnitude ``F`` [N], a direction uniform on the unit sphere (world frame) and a duration
``T ~ U(min_duration_s, max_duration_s)`` [s]. Its magnitude follows the unified trapezoid
``F * trapezoid(t / T)``: a linear rise over the first ``ramp_fraction`` of the duration, a plateau,
and a linear fall over the last ``ramp_fraction`` (the paper's figure gives the shape, not the
fractions; 0.25 is chip_vla's choice). Between perturbations the hand rests for ``U(*rest_s)`` s.

The peak (``peak_mode``):

* ``"uniform"`` — the paper's ``F ~ U(0, max_force_n)`` with ``max_force_n = 40`` (:func:`paper_force_config`);
  with 1/k up to 0.05 m/N the hindsight shift ``(1/k) F`` reaches 2 m, far beyond the arm's reach;
* ``"displacement"`` (chip_vla's CPU default) — a displacement ``d ~ U(0, d_max)`` and
  ``F = min(max_force_n, d / c)`` for the hand's compliance ``c > 0`` (``F ~ U(0, max_force_n)`` when
  ``c = 0``), so the goal shift ``c F`` never exceeds ``d_max`` (SoftMimic bounds the displacement;
  SONIC's code defaults to 20 N). ``d_max`` starts at ``max_displacement_m`` and a trainer may move it
  (:meth:`ForceSchedule.set_max_displacement`, the curriculum :func:`displacement_curriculum`).

Compliance ``c = 1/k`` [m/N] per hand, in ``[0, max_compliance]``: with probability ``p_stiff`` exactly
0 (the stiff mode), with ``p_compliant`` exactly ``max_compliance``, otherwise uniform or log-uniform
(``distribution``). A hand's compliance is resampled when its next perturbation starts (so it can
change within an episode, as online stiff <-> compliant switching does), before the peak is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

PEAK_MODES = ("uniform", "displacement")
COMPLIANCE_DISTRIBUTIONS = ("uniform", "log_uniform")


@dataclass(frozen=True)
class ForceScheduleConfig:
    """Random trapezoid force perturbations on each end-effector."""

    # --- magnitude / timing (paper appendix: 40 N, 1-3 s, trapezoid; see paper_force_config)
    max_force_n: float = 20.0  # peak magnitude bound [N] (paper 40; SONIC's code 20)
    min_duration_s: float = 1.0  # perturbation duration ~ U(min, max) [s]
    max_duration_s: float = 3.0
    ramp_fraction: float = 0.25  # rise and fall, each as a fraction of the duration
    # --- chip_vla's choices
    peak_mode: str = "displacement"  # "uniform": F ~ U(0, max_force_n) (paper) | "displacement": see module
    max_displacement_m: float = 0.15  # initial d_max of "displacement": goal shift (1/k) F <= d_max [m]
    rest_s: tuple[float, float] = (0.0, 2.0)  # pause between perturbations ~ U(lo, hi) [s]

    def __post_init__(self) -> None:
        if self.max_force_n < 0:
            raise ValueError(f"ForceScheduleConfig.max_force_n must be >= 0, got {self.max_force_n}")
        if self.peak_mode not in PEAK_MODES:
            raise ValueError(f"ForceScheduleConfig.peak_mode {self.peak_mode!r} is unknown; modes are: "
                             f"{', '.join(PEAK_MODES)}")
        if self.max_displacement_m < 0:
            raise ValueError(f"ForceScheduleConfig.max_displacement_m must be >= 0, got {self.max_displacement_m}")
        if not 0 < self.min_duration_s <= self.max_duration_s:
            raise ValueError(f"ForceScheduleConfig durations must satisfy 0 < min <= max, got "
                             f"({self.min_duration_s}, {self.max_duration_s})")
        if not 0 < self.ramp_fraction <= 0.5:
            raise ValueError(f"ForceScheduleConfig.ramp_fraction must be in (0, 0.5], got {self.ramp_fraction}")
        if not 0 <= self.rest_s[0] <= self.rest_s[1]:
            raise ValueError(f"ForceScheduleConfig.rest_s must satisfy 0 <= lo <= hi, got {self.rest_s}")


@dataclass(frozen=True)
class ComplianceConfig:
    """Compliance command sampling per hand."""

    max_compliance: float = 0.05  # 1/k upper bound [m/N] (DESIGN.md: [0, 0.05])
    p_stiff: float = 0.25  # probability of exactly 0
    p_compliant: float = 0.0  # probability of exactly max_compliance (issue 9's run: 0.25)
    distribution: str = "uniform"  # of the rest: "uniform" on [0, max] | "log_uniform" on [min_log, max]
    min_log: float = 0.002  # lower end of "log_uniform" [m/N]

    def __post_init__(self) -> None:
        if self.distribution not in COMPLIANCE_DISTRIBUTIONS:
            raise ValueError(f"ComplianceConfig.distribution {self.distribution!r} is unknown; choices are: "
                             f"{', '.join(COMPLIANCE_DISTRIBUTIONS)}")
        if not 0 < self.min_log <= max(self.max_compliance, self.min_log):
            raise ValueError(f"ComplianceConfig.min_log must be in (0, max_compliance], got {self.min_log}")
        if self.max_compliance < 0:
            raise ValueError(f"ComplianceConfig.max_compliance must be >= 0, got {self.max_compliance}")
        if self.p_stiff < 0 or self.p_compliant < 0 or self.p_stiff + self.p_compliant > 1:
            raise ValueError(f"ComplianceConfig: p_stiff, p_compliant must be >= 0 with sum <= 1, got "
                             f"({self.p_stiff}, {self.p_compliant})")


def paper_force_config(**overrides) -> ForceScheduleConfig:
    """The paper's schedule (GPU scale): F ~ U(0, 40) N, 1-3 s, trapezoid, no displacement cap."""
    return replace(ForceScheduleConfig(max_force_n=40.0, peak_mode="uniform"), **overrides)


def displacement_curriculum(progress: float, start_m: float = 0.05, end_m: float = 0.15) -> float:
    """d_max [m] at training ``progress`` in [0, 1]: linear from ``start_m`` to ``end_m``."""
    p = min(max(float(progress), 0.0), 1.0)
    return start_m + p * (end_m - start_m)


def trapezoid(phase: np.ndarray, ramp_fraction: float = 0.25) -> np.ndarray:
    """Unit trapezoid of the normalised time ``phase = t / T``: 0 outside [0, 1], 1 on the plateau."""
    p = np.asarray(phase, float)
    up = p / ramp_fraction
    down = (1.0 - p) / ramp_fraction
    return np.clip(np.minimum(up, down), 0.0, 1.0) * ((p >= 0) & (p <= 1))


def sample_compliance(rng: np.random.Generator, shape: tuple[int, ...], cfg: ComplianceConfig) -> np.ndarray:
    """Compliance commands 1/k [m/N] of ``shape``, stiff and compliant modes over-sampled."""
    u = rng.random(shape)
    if cfg.distribution == "log_uniform" and cfg.max_compliance > 0:
        c = np.exp(rng.uniform(np.log(min(cfg.min_log, cfg.max_compliance)), np.log(cfg.max_compliance), shape))
    else:
        c = rng.uniform(0.0, cfg.max_compliance, shape)
    c = np.where(u < cfg.p_stiff, 0.0, c)
    return np.where(u >= 1.0 - cfg.p_compliant, cfg.max_compliance, c)


def random_unit(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Unit vectors uniform on the sphere, shape ``shape + (3,)``."""
    v = rng.normal(size=shape + (3,))
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


class ForceSchedule:
    """Batched perturbation state for ``(num_envs, num_hands)`` end-effectors.

    :meth:`step` advances by ``dt`` [s] and returns the world-frame forces ``(E, H, 3)`` [N] for the
    coming control period, plus a mask of the hands whose perturbation just started. The commanded
    compliance ``compliance`` (E, H) [m/N] lives here too: resampled from ``compliance_cfg`` at reset and
    when a hand's perturbation starts (always 0 without ``compliance_cfg``), before its peak is drawn.
    """

    def __init__(self, cfg: ForceScheduleConfig, num_envs: int, num_hands: int = 2, seed: int = 0,
                 enabled: bool = True, compliance_cfg: ComplianceConfig | None = None) -> None:
        self.cfg, self.enabled, self.compliance_cfg = cfg, enabled, compliance_cfg
        self.rng = np.random.default_rng(seed)
        self.shape = (num_envs, num_hands)
        self.max_displacement = cfg.max_displacement_m  # d_max of "displacement" [m]
        self.compliance = np.zeros(self.shape)  # commanded 1/k [m/N]
        self.peak = np.zeros(self.shape)  # [N]
        self.direction = np.zeros(self.shape + (3,))
        self.duration = np.ones(self.shape)  # [s]
        self.elapsed = np.zeros(self.shape)  # time since the current perturbation started [s]
        self.rest = np.zeros(self.shape)  # remaining pause before the next one [s]
        self.active = np.zeros(self.shape, bool)
        self.reset(np.ones(num_envs, bool))

    def reset(self, envs: np.ndarray) -> None:
        """Start ``envs`` (bool mask over environments) in a random pause, no force."""
        n = int(envs.sum())
        lo, hi = self.cfg.rest_s
        self.active[envs] = False
        self.elapsed[envs] = 0.0
        self.rest[envs] = self.rng.uniform(lo, max(hi, lo + 1e-6), (n, self.shape[1]))
        self.compliance[envs] = self._draw_compliance((n, self.shape[1]))

    def set_max_displacement(self, d_max: float) -> None:
        """Move the displacement cap d_max [m] (a curriculum); peaks drawn from now on respect it."""
        if d_max < 0:
            raise ValueError(f"ForceSchedule.set_max_displacement: d_max must be >= 0, got {d_max}")
        self.max_displacement = float(d_max)

    def _draw_compliance(self, shape: tuple[int, ...]) -> np.ndarray:
        if self.compliance_cfg is None:
            return np.zeros(shape)
        return sample_compliance(self.rng, shape, self.compliance_cfg)

    def _start(self, mask: np.ndarray) -> None:
        n = int(mask.sum())
        c = self.cfg
        self.compliance[mask] = self._draw_compliance((n,))
        if c.peak_mode == "uniform":
            self.peak[mask] = self.rng.uniform(0.0, c.max_force_n, n)
        else:
            comp = self.compliance[mask]
            d = self.rng.uniform(0.0, self.max_displacement, n)
            f_free = self.rng.uniform(0.0, c.max_force_n, n)
            self.peak[mask] = np.where(comp > 0, np.minimum(c.max_force_n, d / np.maximum(comp, 1e-12)), f_free)
        self.direction[mask] = random_unit(self.rng, (n,))
        self.duration[mask] = self.rng.uniform(c.min_duration_s, c.max_duration_s, n)
        self.elapsed[mask] = 0.0
        self.active[mask] = True

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance ``dt`` [s]; return (forces (E, H, 3) [N], started (E, H) bool)."""
        if not self.enabled:
            return np.zeros(self.shape + (3,)), np.zeros(self.shape, bool)
        self.rest = np.where(self.active, self.rest, self.rest - dt)
        started = ~self.active & (self.rest <= 0.0)
        self._start(started)
        mag = self.peak * trapezoid(self.elapsed / self.duration, self.cfg.ramp_fraction)  # (E, H)
        forces = mag[..., None] * self.direction  # (E, H, 3)
        self.elapsed = np.where(self.active, self.elapsed + dt, self.elapsed)
        done = self.active & (self.elapsed > self.duration)
        if done.any():
            lo, hi = self.cfg.rest_s
            self.active[done] = False
            self.rest[done] = self.rng.uniform(lo, max(hi, lo + 1e-6), int(done.sum()))
        return forces, started
