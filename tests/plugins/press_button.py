"""A fourth task kind, used only by the tests: press a button with the right hand at a commanded 1/k.

It is the worked example of docs/tasks.md "Adding a task": the spec, the scene, the scripted
teleoperator, the success predicate and its failure modes live in this one module, and
``press_button.toml`` names it with ``plugin = "press_button"``. Nothing in chip_vla is edited.

The compliance law makes the force a command: the expert puts the wrist target ``press_depth_m``
behind the button face at 1/k = ``spec.compliance.right``, so the hand presses with about
depth / (1/k) newtons. Success: the hand's force on the button stays above ``min_force_n`` for
``hold_s``; above ``max_force_n`` the button breaks (``pressed_too_hard``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chip_vla.runtime.g1 import add_static_box
from chip_vla.tasks.contacts import Contacts
from chip_vla.tasks.expert_base import ScriptedExpert
from chip_vla.tasks.kind import KindMonitor, TaskKind, register_kind
from chip_vla.tasks.scenes import TaskScene
from chip_vla.tasks.schema import Range
from chip_vla.tasks.spec import TaskSpec
from chip_vla.tasks.success import Evaluator, TaskState, Verdict


@dataclass(frozen=True)
class PressButtonScene:
    button_half_m: tuple[float, float, float] = (0.03, 0.04, 0.04)  # half sizes of the button block
    button_x_m: Range = Range(0.42, 0.46)  # world x of the button face (the robot faces +x)
    button_y_m: Range = Range(-0.22, -0.18)
    button_z_m: float = 0.90


@dataclass(frozen=True)
class PressButtonSuccess:
    min_force_n: float = field(default=2.0, metadata={"min": 0.0})
    max_force_n: float = field(default=30.0, metadata={"min": 0.0})
    hold_s: float = field(default=0.5, metadata={"min": 0.0})


@dataclass(frozen=True)
class PressButtonExpert:
    press_depth_m: float = 0.04  # wrist target behind the button face


@dataclass(frozen=True, kw_only=True)
class PressButtonSpec(TaskSpec):
    scene: PressButtonScene = field(default_factory=PressButtonScene)
    success: PressButtonSuccess = field(default_factory=PressButtonSuccess)
    expert: PressButtonExpert = field(default_factory=PressButtonExpert)


class ButtonScene(TaskScene):
    def __init__(self, spec: PressButtonSpec, seed: int):
        super().__init__(spec, seed)
        s = spec.scene
        self.face = np.array([s.button_x_m.sample(self.rng), s.button_y_m.sample(self.rng), s.button_z_m])

    def populate(self, spec) -> None:
        h = self.spec.scene.button_half_m
        add_static_box(spec, "button", h, [self.face[0] + h[0], self.face[1], self.face[2]], rgba=(0.8, 0.1, 0.1, 1))

    def layout_dict(self) -> dict:
        return {"button_face": self.face.round(4).tolist()}


class ButtonExpert(ScriptedExpert):
    def script(self):
        face = self.env.scene.face
        depth = self.spec.expert.press_depth_m
        yield from self.move(1.5, {1: (face - np.array([0.06, 0.0, 0.0]), "world")})
        yield from self.move(1.0, {1: (face + np.array([depth, 0.0, 0.0]), "world")})
        while True:
            yield


class _ButtonMonitor(KindMonitor):
    def __init__(self, env) -> None:
        self.button = env.g1.body("button")
        self.hand = env.hand_link_bodies[1]

    def observe(self, contacts: Contacts) -> dict:
        return {"extra": {"button_force_n": contacts.force_between(self.hand, {self.button})}}


class ButtonEvaluator(Evaluator):
    def __init__(self, time_limit_s: float, success: PressButtonSuccess):
        super().__init__(time_limit_s)
        self.ok = success
        self.pressed_since: float | None = None
        self.peak_n = 0.0

    def progress(self, s: TaskState) -> float:
        return min(1.0, s.extra.get("button_force_n", 0.0) / self.ok.min_force_n)

    def check(self, s: TaskState) -> Verdict | None:
        f = s.extra.get("button_force_n", 0.0)
        self.peak_n = max(self.peak_n, f)
        if f > self.ok.max_force_n:
            return Verdict(True, False, "pressed_too_hard", self.progress(s))
        if f >= self.ok.min_force_n:
            self.pressed_since = s.time_s if self.pressed_since is None else self.pressed_since
            if s.time_s - self.pressed_since >= self.ok.hold_s:
                return Verdict(True, True, None, 1.0)
        else:
            self.pressed_since = None
        return None

    def timeout_mode(self, s: TaskState, ink_visibility=None) -> str:
        return "too_soft" if self.peak_n > 0 else "button_missed"


class PressButton(TaskKind):
    id = "press_button"
    spec_type = PressButtonSpec
    failure_modes = ("pressed_too_hard", "too_soft", "button_missed")

    def make_scene(self, spec, seed):
        return ButtonScene(spec, seed)

    def make_expert(self, spec, compliance=None):
        return ButtonExpert(spec, compliance)

    def make_evaluator(self, spec):
        return ButtonEvaluator(spec.time_limit_s, spec.success)

    def monitor(self, env):
        return _ButtonMonitor(env)


register_kind(PressButton())
