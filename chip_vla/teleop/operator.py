"""The operator's command state and what each operator command does to it.

:class:`OperatorState` holds exactly what the 35-float action carries (DESIGN.md): 3-point targets in
the **root (pelvis) frame**, per-hand compliance 1/k [m/N], hand closure 0..1, base commands
(vx, vy [m/s], yaw_rate [rad/s], pelvis height [m]); plus which point the keys move. The keyboard
(:meth:`OperatorState.apply`) and the stream (:meth:`OperatorState.set_from_stream`) both edit it,
and :meth:`OperatorState.to_action` is what the session steps the sim with and records.

Moves and rotations are about the root-frame axes (x forward, y left, z up): a rotation key turns
the selected target's orientation ``R <- Rot(axis, +-step) @ R``. Every value is clamped to its
physical range (compliance [0, 0.05] m/N, closure [0, 1], the planner's speed / yaw-rate / height
limits), and the message of each command says what it did.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from chip_vla import layout
from chip_vla.rotations import axis_angle_to_matrix
from chip_vla.runtime.control.locomotion import PlannerConfig
from chip_vla.runtime.control.types import BaseCommand, ThreePoint
from chip_vla.teleop.keymap import Binding

if TYPE_CHECKING:
    from chip_vla.tasks.env import TaskEnv

_AXES = "xyz"
_PLANNER = PlannerConfig()


@dataclass(frozen=True)
class TeleopConfig:
    """How far one key press moves each command."""

    # --- targets
    pos_step_m: float = 0.01  # translation of the selected point per press [m]
    rot_step_deg: float = 5.0  # rotation of the selected point per press [deg]
    # --- hands
    compliance_step: float = 0.005  # 1/k change per press [m/N] (SONIC's deploy: 0.01)
    hand_step: float = 0.25  # closure change per press (0 open .. 1 closed)
    # --- base (kinematic planner)
    speed_step_mps: float = 0.1  # vx / vy change per press [m/s]
    yaw_rate_step: float = 0.2  # yaw-rate change per press [rad/s]
    height_step_m: float = 0.02  # pelvis height change per press [m]
    max_speed_mps: float = _PLANNER.max_speed  # |vx|, |vy| limit [m/s]
    max_yaw_rate: float = _PLANNER.max_yaw_rate  # |yaw_rate| limit [rad/s]
    min_height_m: float = _PLANNER.min_height  # lowest pelvis height command [m]
    max_height_m: float = _PLANNER.max_height  # highest pelvis height command [m]

    def __post_init__(self) -> None:
        for name in ("pos_step_m", "rot_step_deg", "compliance_step", "hand_step", "speed_step_mps",
                     "yaw_rate_step", "height_step_m", "max_speed_mps", "max_yaw_rate"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TeleopConfig.{name} must be a finite value > 0, got {v}")
        if not self.compliance_step <= layout.COMPLIANCE_MAX:
            raise ValueError(f"TeleopConfig.compliance_step must be <= {layout.COMPLIANCE_MAX} m/N, "
                             f"got {self.compliance_step}")
        if not 0 < self.min_height_m < self.max_height_m:
            raise ValueError(f"TeleopConfig.min_height_m/max_height_m must satisfy 0 < min < max, got "
                             f"{self.min_height_m}, {self.max_height_m}")


@dataclass
class StreamCommand:
    """What one stream message sets (None: the message did not carry it)."""

    targets: ThreePoint | None
    compliance: np.ndarray | None  # (2,) 1/k [m/N]
    base: BaseCommand


@dataclass
class OperatorState:
    """The command the operator holds (see module doc)."""

    targets: ThreePoint
    compliance: np.ndarray  # (2,) 1/k [m/N], left, right
    hands: np.ndarray  # (2,) closure 0..1
    base: BaseCommand
    config: TeleopConfig = field(default_factory=TeleopConfig)
    selected: int = 2  # index into layout.POINTS (the right wrist)

    @classmethod
    def from_env(cls, env: TaskEnv, config: TeleopConfig | None = None) -> OperatorState:
        """Hold the pose the env starts in: its reference targets, the task's default compliance, hands
        closed on what they hold at reset, standing height."""
        hold = env.loop.hold_input()
        c = env.spec.compliance
        hands = np.zeros(2)
        for hand, _name in env.scene.in_hand_at_reset():
            hands[hand] = 1.0
        cfg = config or TeleopConfig()
        base = BaseCommand(height=float(np.clip(hold.base.height, cfg.min_height_m, cfg.max_height_m)))
        return cls(targets=hold.targets.copy(), compliance=np.clip([c.left, c.right], 0, layout.COMPLIANCE_MAX),
                   hands=hands, base=base, config=cfg)

    # ------------------------------------------------------------------ output
    def to_action(self) -> np.ndarray:
        """The 35-float action (layout.ACTION_NAMES)."""
        b = self.base
        return np.concatenate([self.targets.to_vector(), self.compliance, self.hands,
                               [b.vx, b.vy, b.yaw_rate, b.height]])

    @property
    def selected_name(self) -> str:
        return layout.POINTS[self.selected]

    # ------------------------------------------------------------------ keyboard
    def apply(self, b: Binding) -> str:
        """Apply one operator command of the key map; returns what it did (for the status line).

        Session commands (episodes, help, quit) are not the state's business: they raise ValueError.
        """
        cfg = self.config
        cmd, arg = b.command, b.arg
        if cmd == "select":
            self.selected = (self.selected + 1) % 3 if not arg else int(arg[0])
            return f"selected {self.selected_name}"
        if cmd == "move":
            axis, sign = arg
            self.targets.pos[self.selected, axis] += sign * cfg.pos_step_m
            p = self.targets.pos[self.selected]
            return f"{self.selected_name} {'+-'[sign < 0]}{_AXES[axis]} -> ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
        if cmd == "rotate":
            axis, sign = arg
            v = np.zeros(3)
            v[axis] = sign * np.deg2rad(cfg.rot_step_deg)
            self.targets.rot[self.selected] = axis_angle_to_matrix(v) @ self.targets.rot[self.selected]
            return f"{self.selected_name} rotated {sign * cfg.rot_step_deg:+.0f} deg about root {_AXES[axis]}"
        if cmd in ("hand_toggle", "hand_step"):
            if self.selected == 0:
                return "the head has no hand: select a wrist (2 / 3) first"
            k = self.selected - 1
            if cmd == "hand_toggle":
                self.hands[k] = 0.0 if self.hands[k] >= 0.5 else 1.0
            else:
                self.hands[k] = float(np.clip(self.hands[k] + arg[0] * cfg.hand_step, 0.0, 1.0))
            return f"{layout.HANDS[k]} hand closure {self.hands[k]:.2f}"
        if cmd == "compliance":
            k, sign = arg
            self.compliance[k] = float(np.clip(round(self.compliance[k] + sign * cfg.compliance_step, 6),
                                               layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX))
            return f"{layout.HANDS[k]} 1/k {self.compliance[k]:.3f} m/N"
        if cmd == "base_velocity":
            comp, sign = arg
            if comp == 2:
                self.base.yaw_rate = float(np.clip(round(self.base.yaw_rate + sign * cfg.yaw_rate_step, 6),
                                                   -cfg.max_yaw_rate, cfg.max_yaw_rate))
            else:
                name = ("vx", "vy")[comp]
                v = getattr(self.base, name) + sign * cfg.speed_step_mps
                setattr(self.base, name, float(np.clip(round(v, 6), -cfg.max_speed_mps, cfg.max_speed_mps)))
            return self.base_text()
        if cmd == "base_stop":
            self.base.vx = self.base.vy = self.base.yaw_rate = 0.0
            return self.base_text()
        if cmd == "base_height":
            self.base.height = float(np.clip(round(self.base.height + arg[0] * cfg.height_step_m, 6),
                                             cfg.min_height_m, cfg.max_height_m))
            return self.base_text()
        raise ValueError(f"{cmd!r} is a session command, not an operator-state command")

    def base_text(self) -> str:
        b = self.base
        return f"base vx {b.vx:+.2f} vy {b.vy:+.2f} m/s, yaw {b.yaw_rate:+.2f} rad/s, height {b.height:.2f} m"

    # ------------------------------------------------------------------ stream
    def set_from_stream(self, cmd: StreamCommand) -> None:
        """Take a stream message's command: targets and compliance when it carries them, the base always."""
        if cmd.targets is not None:
            self.targets = cmd.targets.copy()
        if cmd.compliance is not None:
            self.compliance = np.clip(np.asarray(cmd.compliance, float), layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX)
        cfg = self.config
        self.base = BaseCommand(vx=float(np.clip(cmd.base.vx, -cfg.max_speed_mps, cfg.max_speed_mps)),
                                vy=float(np.clip(cmd.base.vy, -cfg.max_speed_mps, cfg.max_speed_mps)),
                                yaw_rate=float(np.clip(cmd.base.yaw_rate, -cfg.max_yaw_rate, cfg.max_yaw_rate)),
                                height=float(np.clip(cmd.base.height, cfg.min_height_m, cfg.max_height_m)))

    def stop_base(self) -> None:
        """Zero the base velocities (a stale stream), keeping height and targets."""
        self.base.vx = self.base.vy = self.base.yaw_rate = 0.0
