"""One task episode in sim: the G1 + compliant controller + a seeded task scene, stepped at 20 Hz.

:meth:`TaskEnv.step` takes one 35-float action (DESIGN.md) — the policy/dataset rate, 20 Hz — and
runs ``substeps`` control periods (5 for the 100 Hz controller; derived from its ``control_dt``), interpolating the 3-point targets
linearly (positions and rot6d, re-orthonormalised) from the previous action to this one; the
compliance, closure and base commands apply from the first period. After every control period the
grasp model, the ink eraser, the per-hand contact forces and the evaluator are updated.

Observation (``observation.state``, 58 floats): joint positions (29), measured 3-point poses in the
root frame (27), grasp state per hand (2: 1 while the weld holds an object, or for the box while
the hand presses it with more than 1 N). With ``render=True`` the stereo pair is rendered too.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla import layout
from chip_vla.runtime.control.controller import ControllerConfig, ImpedanceConfig
from chip_vla.runtime.control.factory import ControllerChoice, make_controller
from chip_vla.runtime.control.stepping import control_periods, run_policy_step
from chip_vla.runtime.control.types import CommandError, ControlInput
from chip_vla.runtime.g1 import G1ModelConfig, build_model
from chip_vla.runtime.observation import Observation
from chip_vla.runtime.sim.loop import SimControlLoop
from chip_vla.runtime.sim.physics import BaseAssistConfig, SimulationError
from chip_vla.tasks import props
from chip_vla.tasks.contacts import Contacts
from chip_vla.tasks.errors import PolicyError
from chip_vla.tasks.grasp import GraspModel
from chip_vla.tasks.kind import get_kind
from chip_vla.tasks.scenes import TaskScene
from chip_vla.tasks.spec import TaskSpec
from chip_vla.tasks.success import TaskState, Verdict
from chip_vla.tasks.visibility import classify_cells


@dataclass
class StepResult:
    obs: Observation
    reward: float  # task progress in [0, 1]
    done: bool
    success: bool
    failure_mode: str | None
    reason: str | None = None


class TaskEnv:
    """A task in sim. ``reset(seed)`` builds the seeded scene (a fresh model per episode)."""

    def __init__(self, spec: TaskSpec, model_config: G1ModelConfig | None = None, render: bool = False,
                 controller: ControllerChoice | None = None):
        self.spec = spec
        self.controller_choice = controller or ControllerChoice()
        self.model_config = model_config or G1ModelConfig()
        self.render = render
        self.renderer = None
        self.scene: TaskScene | None = None

    # ------------------------------------------------------------------ build / reset
    def reset(self, seed: int) -> Observation:
        spec = self.spec
        self.kind = get_kind(spec.kind)
        self.scene = self.kind.make_scene(spec, seed)
        self.g1 = build_model(self.model_config, self.scene)
        imp = ImpedanceConfig(unidirectional=spec.controller.unidirectional, axis=spec.controller.axis)
        controller = make_controller(self.controller_choice, self.g1, ControllerConfig(impedance=imp))
        self.loop = SimControlLoop(self.g1, controller, assist=BaseAssistConfig(
            mode=spec.base_assist, timeconst=spec.base_assist_timeconst_s),  # type: ignore[arg-type]
            coupling_impl=self.controller_choice.impl)
        self.loop.reset(self.scene.initial_qpos(self.g1))
        self.substeps = control_periods(self.loop.control_dt)  # control periods per 20 Hz action
        self.sim = self.loop.sim
        self.m, self.d = self.sim.m, self.sim.d
        m = self.m
        self.hand_bodies = tuple(self.g1.body(props.hand_body(s)) for s in ("left", "right"))
        self.hand_link_bodies = [{self.g1.body(f"{s}_{lk}") for lk in props.HAND_LINKS} for s in ("left", "right")]
        hand_geoms = tuple([props.geom_id(m, n) for n in props.hand_geoms(s)] for s in ("left", "right"))
        self.grasp = GraspModel(m, self.d, spec.grasp, self.scene.graspables(self.g1), self.hand_bodies,
                                hand_geoms)  # type: ignore[arg-type]
        for hand, name in self.scene.in_hand_at_reset():
            self.grasp.attach(hand, name)
        mujoco.mj_forward(m, self.d)
        ink_thr = getattr(getattr(spec, "scene", None), "ink", None)
        self.ink = self.scene.ink_board(self.g1, self.d, ink_thr.force_threshold_n) if ink_thr else None
        self.evaluator = self.kind.make_evaluator(spec)
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._robot_bodies = set(range(1, self.g1.body("base_assist_anchor")))
        # the `fell` predicate's torso signals: torso/head (and pelvis, waist) resting on a fixed prop
        self._torso = self.g1.body("torso_link")
        self._trunk_bodies = {self.g1.root_body, self._torso} | {self.g1.body(f"waist_{j}_link") for j in ("yaw", "roll")}
        self._fixture_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] not in self._robot_bodies
                               and m.body_weldid[m.geom_bodyid[g]] == 0 and g != self._floor}
        self.contact_peak = np.zeros(2)
        self.contact_sum = np.zeros(2)
        self.contact_steps = np.zeros(2, int)
        self.last_contact = np.zeros(2)
        self.steps = 0
        self.control_steps = 0
        self._prev: ControlInput | None = None
        self.last_verdict = Verdict(False, False, None, 0.0)
        self.monitor = self.kind.monitor(self)
        if self.render and self.renderer is None:
            from chip_vla.runtime.sim.render import StereoRenderer

            self.renderer = StereoRenderer(self.g1)
        elif self.renderer is not None:
            self._rebind_renderer()
        return self.observation()

    def _rebind_renderer(self) -> None:
        from chip_vla.runtime.sim.render import StereoRenderer

        self.renderer.close()
        self.renderer = StereoRenderer(self.g1)

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    # ------------------------------------------------------------------ observation
    @property
    def time_s(self) -> float:
        return float(self.d.time)

    def grasp_state(self) -> np.ndarray:
        g = self.grasp.grasp_vector()
        extra = self.monitor.grasp_contact(self.last_contact)
        return g if extra is None else np.maximum(g, extra)

    def render_stereo(self) -> dict[str, np.ndarray]:
        """The head-camera pair now, {'left', 'right'}: (H, W, 3) uint8 (renderer made on first use).

        For action sources that look only every few steps (a chunked policy): the env then runs
        with ``render=False`` and the pair is rendered only when asked for.
        """
        if self.renderer is None:
            from chip_vla.runtime.sim.render import StereoRenderer

            self.renderer = StereoRenderer(self.g1)
        left, right = self.renderer.stereo(self.d)
        return {"left": left, "right": right}

    def observation(self) -> Observation:
        pr = self.sim.proprio()
        state = np.concatenate([pr.q, self.sim.three_point_vector(), self.grasp_state()])
        imgs = self.render_stereo() if self.render else {}
        return Observation(state=state, time_s=self.time_s, instruction=self.spec.instruction, images=imgs)

    # ------------------------------------------------------------------ contacts
    def _contacts(self) -> dict:
        """Per-hand normal contact force [N] (hand links + the object the hand welds), the trunk-on-fixture
        flag, and the task kind's own signals (read by its monitor from the same contacts)."""
        c = Contacts.read(self.m, self.d)
        held_bodies = [self.grasp.objects[h].body if h else -1 for h in self.grasp.state.held]
        hand_f = np.array([c.force_on_bodies(self.hand_link_bodies[k] | {held_bodies[k]}) for k in (0, 1)])
        return {"hand_f": hand_f, "trunk_fixture": c.body_geom_pair(self._trunk_bodies, self._fixture_geoms),
                "kind": self.monitor.observe(c)}

    def task_state(self, flags: dict | None = None) -> TaskState:
        d = self.d
        flags = flags if flags is not None else self._contacts()
        R = d.xmat[self.g1.root_body].reshape(3, 3)
        ink = self.ink
        return TaskState(time_s=self.time_s, pelvis_height_m=self.sim.pelvis_height(), pelvis_up_z=float(R[2, 2]),
                         held=tuple(self.grasp.state.held), ink_total=ink.n_cells if ink else 0,
                         ink_left=ink.n_left if ink else 0, torso_up_z=float(d.xmat[self._torso][8]),
                         trunk_on_fixture=flags["trunk_fixture"], **flags["kind"])

    # ------------------------------------------------------------------ step
    def _decode(self, action: np.ndarray) -> ControlInput:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (layout.ACTION_DIM,):
            raise PolicyError(f"step {self.steps}: action has {a.size} floats, expected {layout.ACTION_DIM}")
        try:
            return ControlInput.from_action(a)
        except CommandError as e:
            raise PolicyError(f"step {self.steps}: {e}") from e

    def step(self, action: np.ndarray) -> StepResult:
        """One 20 Hz action (see module doc). Bad actions and divergence end the episode as failures."""
        try:
            cmd = self._decode(action)
        except PolicyError as e:
            bad_nan = not np.all(np.isfinite(np.asarray(action, dtype=np.float64).reshape(-1)))
            return self._end("nan" if bad_nan else "bad_action", str(e))
        prev = self._prev or cmd
        verdict = self.last_verdict
        try:
            for _ in run_policy_step(self.loop, prev, cmd):
                self.control_steps += 1
                self.grasp.update(cmd.hands)
                if self.ink is not None:
                    self.ink.update()
                flags = self._contacts()
                hf = flags["hand_f"]
                self.last_contact = hf
                self.contact_peak = np.maximum(self.contact_peak, hf)
                touching = hf > 0.1
                self.contact_sum += np.where(touching, hf, 0.0)
                self.contact_steps += touching
                verdict = self.evaluator.update(self.task_state(flags))
                if verdict.done:
                    break
        except SimulationError as e:
            return self._end("nan", str(e))
        self._prev = cmd
        self.steps += 1
        self.last_verdict = verdict
        mode = verdict.failure_mode
        if verdict.done and not verdict.success and mode is None:
            mode = self.timeout_mode()
        return StepResult(self.observation(), verdict.progress, verdict.done, verdict.success, mode)

    def _end(self, mode: str, reason: str) -> StepResult:
        self.steps += 1
        v = self.last_verdict
        return StepResult(Observation(np.zeros(layout.STATE_DIM), self.time_s, self.spec.instruction), v.progress,
                          True, False, mode, reason)

    def timeout_mode(self) -> str:
        vis = None
        if self.ink is not None and self.ink.n_left > 0:
            cam = self.model_config.cameras
            occluders = self._robot_bodies | {o.body for o in self.grasp.objects.values() if o.name == "wiper"}
            vis = classify_cells(self.m, self.d, self.ink.cell_positions_w(), ("left", "right"),
                                 cam.width / cam.height, occluders)
            self.ink_visibility = vis
        return self.evaluator.timeout_mode(self.task_state(), vis)

    def mean_contact(self) -> np.ndarray:
        return np.where(self.contact_steps > 0, self.contact_sum / np.maximum(self.contact_steps, 1), 0.0)

    @property
    def assists(self) -> dict:
        """The sim shortcuts of this task (reported in eval output)."""
        return {"base_assist": self.spec.base_assist, "base_assist_timeconst_s": self.spec.base_assist_timeconst_s,
                "grasp_assist": self.spec.grasp.assist,
                "grasp_break_force_n": self.spec.grasp.break_force_n}
