"""The control loop that couples a :class:`LocalController` to the MuJoCo sim at the control rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip_vla.runtime.control.controller import ControllerConfig, LocalController, ModelBasedController
from chip_vla.runtime.control.types import BaseCommand, ControlInput, MotorCommand
from chip_vla.runtime.g1 import G1Model
from chip_vla.runtime.sim.physics import BaseAssistConfig, G1Sim


@dataclass
class LoopStats:
    control_steps: int = 0
    saturated_steps: int = 0  # control steps where a motor command hit its effort limit
    warnings: int = 0


class SimControlLoop:
    """Sim + a :class:`LocalController` (default: the model-based one), stepped one control period at a time."""

    def __init__(self, g1: G1Model, controller: LocalController | None = None,
                 assist: BaseAssistConfig | None = None, controller_config: ControllerConfig | None = None,
                 coupling_impl: str = "compiled"):
        self.g1 = g1
        self.sim = G1Sim(g1, assist, coupling_impl=coupling_impl)
        self.controller = controller or ModelBasedController(g1, controller_config)
        dt = self.controller.control_dt
        self.substeps = max(1, int(round(dt / g1.model.opt.timestep)))
        self.stats = LoopStats()
        self.last_command: MotorCommand | None = None

    @property
    def control_dt(self) -> float:
        return self.substeps * self.g1.model.opt.timestep

    def reset(self, qpos: np.ndarray | None = None) -> None:
        pr = self.sim.reset(qpos)
        self.controller.reset(pr)
        self.stats = LoopStats()

    def hold_input(self, height: float | None = None) -> ControlInput:
        """A command that holds the current reference pose (after reset)."""
        h = self.sim.pelvis_height() if height is None else height
        return ControlInput(targets=self.controller.current_targets(), compliance=np.zeros(2), hands=np.zeros(2),
                            base=BaseCommand(height=h))

    def step(self, cmd: ControlInput) -> None:
        pr = self.sim.proprio()
        mc = self.controller.step(cmd, pr)
        diag = self.controller.diag
        if diag is not None and diag.planner is not None:
            self.sim.set_assist_target(diag.planner.root_pos_w, diag.planner.root_yaw_w, diag.planner.stepping
                                       or abs(cmd.base.vx) + abs(cmd.base.vy) + abs(cmd.base.yaw_rate) > 0.02)
            self.stats.saturated_steps += int(np.any(diag.saturated))
            self.stats.warnings += len(diag.warnings)
        self.sim.apply(mc)
        self.last_command = mc
        self.sim.step(self.substeps)
        self.stats.control_steps += 1
