"""An episode source that runs a task in sim with an action source (the scripted teleoperator by default).

:class:`TaskEpisodeSource` is what ``chip-vla collect`` records: for episode seed ``s`` it builds the
task's :class:`~chip_vla.tasks.env.TaskEnv` (stereo pair rendered at ``image_size`` every 20 Hz
step), runs the policy (``chip_vla.tasks.policy.PolicySpec``: the expert, or any importable action
source) and yields one :class:`~chip_vla.data.source.Frame` per step:

* ``left``/``right``: the pair rendered at :data:`~chip_vla.runtime.sim.policy_pixels.RENDER_SIZE` and
  brought to ``image_size`` by :func:`~chip_vla.runtime.sim.policy_pixels.policy_pixels` (the image
  path evaluation uses too);
* ``state``: the observation the action was chosen from (time t);
* ``action``: the 35-float action emitted at t (the clean expert action: the label);
* ``contact_force``: per-hand normal contact force at t [N];
* ``assists``: ``base_assist`` engaged at t (the weld holds the pelvis), ``grasp_assist`` a weld
  grasp holds an object at t.

``action_noise`` σ > 0 (DART-style corrective data): the env executes the expert's action plus
Gaussian noise on the wrist positions (σ [m]) and rotations (σ [rad] about a random axis, applied in
rot6d), while the frame keeps the clean expert action as the label; ``info["action_noise"]`` records
σ per episode in ``meta/chip_vla.json``. Noise is seeded by the episode seed.

It returns an :class:`~chip_vla.data.source.EpisodeResult` with the evaluator's verdict; ``info``
holds ``failure_mode``, ``time_s``, ``seed``, the seeded layout and the expert's phase timeline
(``phases``: ``[[first_frame, name], ...]``, used by the per-phase compliance metric).

It is a frozen dataclass of plain values, so ``record_episodes(..., workers=2)`` can pickle it
into worker processes (one sim and one GL context per process).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from chip_vla.data.source import EpisodeResult, EpisodeSpec, Frame

IMAGE_PATH = "render 128 px -> area resize (runtime/sim/policy_pixels.py)"  # recorded per episode (info)


@dataclass(frozen=True)
class TaskEpisodeSource:
    """Run ``task_id`` with ``policy`` and yield its frames (see module doc)."""

    task_id: str  # a task id (chip_vla/tasks/specs/<id>.toml)
    image_size: tuple[int, int] = (128, 128)  # (H, W) of each recorded head-camera image [px]
    policy_kind: str = "expert"  # chip_vla.tasks.policy.PolicySpec.kind
    policy_target: str | None = None  # "module:Factory" for policy_kind "import"
    compliance: tuple[float, float] | None = None  # expert only: fixed 1/k per hand (ablation demos)
    time_limit_s: float | None = None  # override the task's time limit (short test episodes)
    action_noise: float = 0.0  # σ of the executed-action noise (wrist position [m], rotation [rad]); 0: off

    def __post_init__(self) -> None:
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ValueError(f"TaskEpisodeSource.image_size must be (H, W) >= 8 px, got {self.image_size}")
        if not 0.0 <= self.action_noise <= 0.1:
            raise ValueError(f"TaskEpisodeSource.action_noise must be in [0, 0.1] (m / rad), got {self.action_noise}")

    def cameras(self):
        """The stereo pair's intrinsics/extrinsics for ``meta/chip_vla.json``."""
        from chip_vla.data.features import stereo_pair
        from chip_vla.runtime.g1 import StereoCameraConfig

        c = StereoCameraConfig()
        h, w = self.image_size
        return stereo_pair(w, h, vfov_deg=c.fovy_deg, baseline_m=c.baseline_m, pitch_down_deg=c.pitch_down_deg)

    def __call__(self, spec: EpisodeSpec) -> Iterator[Frame]:
        from chip_vla.runtime.g1 import G1ModelConfig
        from chip_vla.runtime.sim.policy_pixels import policy_pixels, render_camera_config
        from chip_vla.tasks import load_task
        from chip_vla.tasks.env import TaskEnv
        from chip_vla.tasks.evaluate import plain_layout
        from chip_vla.tasks.policy import PolicySpec, make_policy

        task = load_task(self.task_id)
        if self.time_limit_s is not None:
            task = dataclasses.replace(task, time_limit_s=float(self.time_limit_s))
        seed = int(spec.seed if spec.seed is not None else spec.attempt)
        policy = make_policy(PolicySpec(kind=self.policy_kind, target=self.policy_target,
                                        compliance=self.compliance), task)
        env = TaskEnv(task, G1ModelConfig(cameras=render_camera_config()), render=True)
        noise_rng = np.random.default_rng([seed, 0xDA27])
        phases: list[list] = []
        res = None
        try:
            obs = env.reset(seed)
            policy.reset(env, seed)
            while True:
                action = np.asarray(policy.select_action(obs), dtype=np.float64).reshape(-1)
                phase = str(getattr(policy, "phase", ""))
                if phase and (not phases or phases[-1][1] != phase):
                    phases.append([env.steps, phase])
                assists = np.array([float(env.sim.assist_active), float(any(h is not None for h in env.grasp.state.held))])
                yield Frame(left=policy_pixels(obs.images["left"], self.image_size),
                            right=policy_pixels(obs.images["right"], self.image_size),
                            state=obs.state.astype(np.float32), action=action.astype(np.float32),
                            contact_force=env.last_contact.astype(np.float32), assists=assists.astype(np.float32))
                res = env.step(perturb_action(action, self.action_noise, noise_rng))
                if res.done:
                    break
                obs = res.obs
        finally:
            env.close()
        info = {"failure_mode": None if res.success else res.failure_mode, "reason": res.reason,
                "time_s": round(env.time_s, 3), "seed": seed, "policy": self.policy_kind, "phases": phases,
                "action_noise": float(self.action_noise), "image_path": IMAGE_PATH,
                "peak_contact_force_n": [float(v) for v in env.contact_peak],
                "layout": plain_layout(env.scene.layout_dict())}
        return EpisodeResult(success=bool(res.success), instruction=task.instruction, info=info)



def perturb_action(action: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The executed action: ``action`` with N(0, σ²) on each wrist position [m] and a rotation of N(0, σ²) [rad]
    about a random axis on each wrist's rot6d (head, compliance, closure, base untouched). σ = 0: ``action``."""
    if sigma <= 0.0:
        return action
    from chip_vla import layout
    from chip_vla.rotations import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix

    out = np.array(action, dtype=np.float64, copy=True)
    for side in ("left_wrist", "right_wrist"):
        pos, rot = layout.ACTION[f"{side}.pos"], layout.ACTION[f"{side}.rot6d"]
        out[pos] += rng.normal(0.0, sigma, 3)
        axis = rng.normal(size=3)
        dR = axis_angle_to_matrix(axis / (np.linalg.norm(axis) + 1e-12) * rng.normal(0.0, sigma))
        out[rot] = matrix_to_rot6d(dR @ rot6d_to_matrix(out[rot]))
    return out
