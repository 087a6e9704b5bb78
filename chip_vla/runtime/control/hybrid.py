"""A learned CHIP upper body with the model-based legs and planner, behind the :class:`LocalController` Protocol.

The CHIP policies of :mod:`chip_vla.chip` are trained on the fixed-base upper body (waist + arms, 17
joints): their 12 leg actions are zero (``q* = default``), which does not balance a floating G1. So
:class:`HybridController` runs two controllers on the same command and proprioception:

* the :class:`~chip_vla.runtime.control.controller.ModelBasedController` every ``control_dt`` (its
  rate): the lower-body planner, the leg PD with gravity/contact feed-forward, the reach envelope,
  the hold target after ``reset`` and the planner path — everything but the upper-body joints;
* the :class:`~chip_vla.runtime.control.learned_controller.LearnedController` every
  ``learned.control_dt`` (SONIC's 50 Hz, an integer multiple of the model-based period; its command
  is held in between): the **waist and arm** joint targets with SONIC's PD gains.

The motor command takes joints 12..28 (MuJoCo order) from the learned controller and the legs from
the model-based one; the model-based joint couplings are kept only where all their joints are legs.
A learned-controller fault (NaN, layout) latches damping on the upper body only; the legs keep
balancing. ``diag`` is the model-based step's planner with both controllers' warnings and the
upper-body saturation of the learned one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from chip_vla.layout import NUM_JOINTS
from chip_vla.runtime.control.config import ControllerConfig
from chip_vla.runtime.control.controller import ModelBasedController
from chip_vla.runtime.control.learned_controller import LearnedController, LearnedControllerConfig
from chip_vla.runtime.control.locomotion import PlannerOutput
from chip_vla.runtime.control.types import ControlInput, MotorCommand, Proprio, ThreePoint
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.g1 import G1Model

LEGS = np.arange(12)  # MuJoCo-order leg joints
UPPER = np.arange(12, NUM_JOINTS)  # waist + arms


class HybridRateError(ChipRuntimeError, ValueError):
    """The learned policy's period is not an integer multiple of the model-based controller's."""


@dataclass
class HybridDiagnostics:
    """:class:`~chip_vla.runtime.control.controller.StepDiagnostics` of a hybrid step."""

    planner: PlannerOutput | None
    saturated: np.ndarray  # (29,) legs: model-based effort limit; upper body: learned action clip
    target_clipped: np.ndarray  # (3,) the model-based reach envelope (the learned policy sees unclipped targets)
    warnings: list[str] = field(default_factory=list)


class HybridController:
    """Learned waist + arms (ONNX), model-based legs and planner."""

    def __init__(self, g1: G1Model, onnx_path: str | Path, config: ControllerConfig | None = None,
                 learned_config: LearnedControllerConfig | None = None) -> None:
        self.model = ModelBasedController(g1, config)
        self.learned = LearnedController(onnx_path, learned_config, g1=g1)
        ratio = self.learned.control_dt / self.model.control_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise HybridRateError(f"learned controller period {self.learned.control_dt} s is not an integer multiple "
                                  f"of the model-based period {self.model.control_dt} s; set "
                                  "LearnedControllerConfig.control_dt (or ControllerConfig's rate) to match")
        self.every = int(round(ratio))
        self._k = 0
        self._upper: MotorCommand | None = None
        self.diag: HybridDiagnostics | None = None

    @property
    def control_dt(self) -> float:
        return self.model.control_dt

    @property
    def fault(self) -> str | None:
        return self.learned.fault

    def reset(self, proprio: Proprio) -> None:
        self.model.reset(proprio)
        self.learned.reset(proprio)
        self._k, self._upper, self.diag = 0, None, None

    def step(self, cmd: ControlInput, proprio: Proprio) -> MotorCommand:
        legs = self.model.step(cmd, proprio)
        if self._upper is None or self._k % self.every == 0:
            self._upper = self.learned.step(cmd, proprio)
        self._k += 1
        up = self._upper
        out = MotorCommand(q=legs.q.copy(), dq=legs.dq.copy(), kp=legs.kp.copy(), kd=legs.kd.copy(),
                           tau=legs.tau.copy())
        for name in ("q", "dq", "kp", "kd", "tau"):
            getattr(out, name)[UPPER] = getattr(up, name)[UPPER]
        if legs.coupling:
            out.coupling = [(j, C, E) for j, C, E in legs.coupling if np.all(np.isin(j, LEGS))] or None
        md, ld = self.model.diag, self.learned.diag
        saturated = np.array(md.saturated, bool).copy() if md is not None else np.zeros(NUM_JOINTS, bool)
        saturated[UPPER] = ld.saturated[UPPER] if ld is not None else False
        warnings = (list(md.warnings) if md is not None else []) + (list(ld.warnings) if ld is not None else [])
        if self.learned.fault is not None:
            warnings.append(self.learned.fault)
        self.diag = HybridDiagnostics(planner=md.planner if md is not None else None, saturated=saturated,
                                      target_clipped=np.array(md.target_clipped) if md is not None else np.zeros(3, bool),
                                      warnings=warnings)
        return out

    def current_targets(self) -> ThreePoint:
        return self.model.current_targets()

    def reach_spheres(self) -> tuple[np.ndarray, float]:
        return self.model.reach_spheres()

    def path_pose(self) -> tuple[np.ndarray, float]:
        return self.model.path_pose()


def make_learned_controller(g1: G1Model, onnx_path: str | Path, config: ControllerConfig | None = None
                            ) -> HybridController:
    """The learned CHIP controller for a task env: ``onnx_path``'s upper body + the model-based legs/planner."""
    return HybridController(g1, onnx_path, config)
