"""CHIP's recipe as terms of mjlab's G1 motion-tracking task (GPU scale).

Plugged into ``mjlab.tasks.tracking`` (a BeyondMimic re-implementation) by
:func:`chip_tracking_env_cfg`:

* event ``chip_perturbation`` (``mode="step"``, :class:`chip_perturbation`): per-env, per-wrist
  trapezoid forces (1-3 s, random direction; :mod:`chip_vla.chip.perturbation`'s schedule in torch;
  peaks from a drawn displacement, ``(1/k) F <= 0.15 m`` and ``F <= 20 N``, or the paper's U(0, 40) N
  with ``paper_forces``) as pure forces at the 3-point wrist points (``*_wrist_yaw_link`` +
  (0.18, -+0.025, 0); the torque is taken about the body's COM, where MuJoCo applies
  ``xfrc_applied``), compliance 1/k per hand resampled at each perturbation start;
* actor observations: the **hindsight** 3-point goal (:func:`chip_hindsight_3point_b`: head and wrist
  positions of the reference in the reference anchor frame, wrists shifted by ``-(1/k) R^T f``; the
  three orientations as rotation-matrix columns like mjlab's own terms), the compliance command x 10,
  the lower-body joint reference (SONIC's planner stand-in) and 10-step histories of joint positions,
  velocities, last actions and base angular velocity. mjlab's dense ``command`` term is removed from
  the actor — with it the policy would read the unmodified arm reference and never need to yield;
* critic: mjlab's privileged terms plus the true wrist forces in the anchor frame;
* rewards and terminations: mjlab's tracking terms **unchanged** — they are computed on the
  unmodified reference motion, which is the CHIP recipe.

Train on GPUs (mjlab's launcher and rsl_rl runner; see docs/chip.md)::

    python -m chip_vla.chip.mjlab_task train --motion-file motion.npz --num-envs 4096 --mode chip

The CPU smoke test builds the env with a handful of worlds on a synthetic standing motion
(:func:`synthetic_motion_npz`) and steps it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

TASK_ID = "ChipVla-Tracking-Flat-Unitree-G1-CHIP"
WRIST_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
WRIST_OFFSETS = ((0.18, -0.025, 0.0), (0.18, 0.025, 0.0))  # body frame [m] (DESIGN.md 3 points)
HEAD_BODY, HEAD_OFFSET = "torso_link", (0.0, 0.0, 0.35)
HISTORY = 10


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4), (w, x, y, z)."""
    w, xyz = q[..., :1], q[..., 1:]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


class chip_perturbation:
    """Event term (``mode="step"``): CHIP wrist forces and compliance commands, one state per env."""

    def __init__(self, cfg, env) -> None:
        p = cfg.params
        self.asset = env.scene[p["asset_cfg"].name]
        self.body_ids = self.asset.find_bodies(WRIST_BODIES, preserve_order=True)[0]
        self.E, self.dev, self.dt = env.num_envs, env.device, env.step_dt
        self.max_force = float(p.get("max_force_n", 40.0))
        d = p.get("max_displacement_m")  # None: the paper's uncapped U(0, max_force_n)
        self.max_disp = None if d is None else float(d)
        self.duration_s = tuple(p.get("duration_s", (1.0, 3.0)))
        self.rest_s = tuple(p.get("rest_s", (0.0, 2.0)))
        self.ramp = float(p.get("ramp_fraction", 0.25))
        self.c_max = float(p.get("max_compliance", 0.05))
        self.p_modes = (float(p.get("p_stiff", 0.25)), float(p.get("p_compliant", 0.25)))
        self.use_compliance = bool(p.get("use_compliance", True))  # False: FALCON-style baseline
        self.offsets = torch.tensor(WRIST_OFFSETS, device=self.dev)
        shape = (self.E, 2)
        z = lambda *s: torch.zeros(*s, device=self.dev)  # noqa: E731
        self.peak, self.duration, self.elapsed, self.rest = z(shape), torch.ones(shape, device=self.dev), z(shape), z(shape)
        self.direction, self.force_w = z(*shape, 3), z(*shape, 3)
        self.active = torch.zeros(shape, dtype=torch.bool, device=self.dev)
        self.compliance = z(shape)
        self.reset(None)

    def _u(self, n: int, lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(n, device=self.dev)

    def _compliance(self, n: int) -> torch.Tensor:
        if not self.use_compliance:
            return torch.zeros(n, device=self.dev)
        u = torch.rand(n, device=self.dev)
        c = self._u(n, 0.0, self.c_max)
        c = torch.where(u < self.p_modes[0], torch.zeros_like(c), c)
        return torch.where(u >= 1.0 - self.p_modes[1], torch.full_like(c, self.c_max), c)

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        ids = torch.arange(self.E, device=self.dev) if env_ids is None else env_ids
        n = len(ids)
        self.active[ids] = False
        self.elapsed[ids] = 0.0
        self.force_w[ids] = 0.0
        self.rest[ids] = self._u(2 * n, *self.rest_s).view(n, 2)
        self.compliance[ids] = self._compliance(2 * n).view(n, 2)

    def __call__(self, env, env_ids, asset_cfg, **_) -> None:
        dt = self.dt
        self.rest = torch.where(self.active, self.rest, self.rest - dt)
        start = ~self.active & (self.rest <= 0)
        n = int(start.sum())
        if n:
            self.compliance[start] = self._compliance(n)
            f_free = self._u(n, 0.0, self.max_force)
            if self.max_disp is None:  # the paper's U(0, 40) N
                self.peak[start] = f_free
            else:  # a drawn displacement: (1/k) F <= d_max (chip_vla.chip.perturbation, "displacement")
                c = self.compliance[start]
                f_cap = self._u(n, 0.0, self.max_disp) / c.clamp_min(1e-12)
                self.peak[start] = torch.where(c > 0, torch.clamp(f_cap, max=self.max_force), f_free)
            d = torch.randn(n, 3, device=self.dev)
            self.direction[start] = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            self.duration[start] = self._u(n, *self.duration_s)
            self.elapsed[start] = 0.0
            self.active |= start
        phase = self.elapsed / self.duration
        trap = torch.clamp(torch.minimum(phase, 1 - phase) / self.ramp, 0, 1) * self.active
        self.force_w = (self.peak * trap)[..., None] * self.direction  # (E, 2, 3)
        self.elapsed = torch.where(self.active, self.elapsed + dt, self.elapsed)
        done = self.active & (self.elapsed > self.duration)
        if done.any():
            self.active &= ~done
            self.rest[done] = self._u(int(done.sum()), *self.rest_s)
        self.asset.write_external_wrench_to_sim(self.force_w, self.torque_about_com(), body_ids=self.body_ids)

    def torque_about_com(self) -> torch.Tensor:
        """(E, 2, 3) torque making ``force_w`` a pure force at the wrist 3-point points.

        MuJoCo applies ``xfrc_applied`` at the body's centre of mass, so the lever arm runs from the COM
        (``body_com_pos_w``) to the point ``link origin + R offset``, not from the link frame origin.
        """
        data = self.asset.data
        q = data.body_link_quat_w[:, self.body_ids]  # (E, 2, 4)
        point = data.body_link_pos_w[:, self.body_ids] + quat_apply(q, self.offsets.expand(self.E, 2, 3))
        return torch.cross(point - data.body_com_pos_w[:, self.body_ids], self.force_w, dim=-1)


def _chip(env, event_name: str) -> chip_perturbation:
    return env.event_manager.get_term_cfg(event_name).func


def _point_pos(pos_w, quat_w, offset, idx):
    off = torch.tensor(offset, device=pos_w.device).expand(pos_w.shape[0], 3)
    return pos_w[:, idx] + quat_apply(quat_w[:, idx], off)


def chip_hindsight_3point_b(env, command_name: str, event_name: str) -> torch.Tensor:
    """(E, 9 + 18): hindsight [left, right, head] positions and rotation columns, reference anchor frame."""
    from mjlab.utils.lab_api.math import matrix_from_quat, quat_apply_inverse, quat_inv, quat_mul

    cmd = env.command_manager.get_term(command_name)
    chip = _chip(env, event_name)
    names = list(cmd.cfg.body_names)
    li, ri, hi = (names.index(n) for n in (*WRIST_BODIES, HEAD_BODY))
    pw, qw = cmd.body_pos_w, cmd.body_quat_w  # reference (E, B, 3/4)
    pts = torch.stack([_point_pos(pw, qw, WRIST_OFFSETS[0], li), _point_pos(pw, qw, WRIST_OFFSETS[1], ri),
                       _point_pos(pw, qw, HEAD_OFFSET, hi)], 1)  # (E, 3, 3)
    a_p, a_q = cmd.anchor_pos_w, cmd.anchor_quat_w
    rel = quat_apply_inverse(a_q[:, None].expand(-1, 3, -1), pts - a_p[:, None])  # (E, 3, 3)
    f_b = quat_apply_inverse(cmd.robot_anchor_quat_w[:, None].expand(-1, 2, -1), chip.force_w)  # robot root frame
    rel = torch.cat([rel[:, :2] - chip.compliance[..., None] * f_b, rel[:, 2:]], 1)  # g - (1/k) R^T f
    q_rel = quat_mul(quat_inv(a_q)[:, None].expand(-1, 3, -1), qw[:, [li, ri, hi]])
    rot = matrix_from_quat(q_rel)[..., :2].reshape(env.num_envs, 18)
    return torch.cat([rel.reshape(env.num_envs, 9), rot], 1)


def chip_compliance(env, event_name: str) -> torch.Tensor:
    """(E, 2): 1/k x 10 (SONIC's deploy scaling)."""
    return 10.0 * _chip(env, event_name).compliance


def chip_force_b(env, command_name: str, event_name: str) -> torch.Tensor:
    """(E, 6): privileged true wrist forces in the robot anchor frame / 40 N."""
    from mjlab.utils.lab_api.math import quat_apply_inverse

    cmd = env.command_manager.get_term(command_name)
    f = _chip(env, event_name).force_w
    return (quat_apply_inverse(cmd.robot_anchor_quat_w[:, None].expand(-1, 2, -1), f) / 40.0).reshape(env.num_envs, 6)


def lower_body_reference(env, command_name: str) -> torch.Tensor:
    """(E, 24): reference leg joint positions and velocities (the planner's lower-body reference)."""
    cmd = env.command_manager.get_term(command_name)
    ids = cmd.robot.find_joints((r".*_hip_.*", r".*_knee_.*", r".*_ankle_.*"), preserve_order=True)[0]
    return torch.cat([cmd.joint_pos[:, ids], cmd.joint_vel[:, ids]], 1)


def chip_tracking_env_cfg(motion_file: str, num_envs: int = 4096, use_compliance: bool = True,
                          perturb: bool = True, play: bool = False, paper_forces: bool = False):
    """mjlab's G1 flat tracking config with CHIP's terms (``use_compliance=False``: FALCON-style;
    ``perturb=False``: the no-perturbation baseline). ``paper_forces``: the paper's U(0, 40) N peaks;
    otherwise peaks from a drawn displacement (1/k) F <= 0.15 m, at most 20 N (SONIC's default)."""
    from mjlab.managers.event_manager import EventTermCfg
    from mjlab.managers.observation_manager import ObservationTermCfg
    from mjlab.managers.scene_entity_config import SceneEntityCfg
    from mjlab.tasks.tracking.config.g1.env_cfgs import unitree_g1_flat_tracking_env_cfg

    cfg = unitree_g1_flat_tracking_env_cfg(has_state_estimation=False, play=play)
    cfg.scene.num_envs = num_envs
    cfg.commands["motion"].motion_file = motion_file
    ev = "chip_perturbation"
    if perturb:
        cfg.events[ev] = EventTermCfg(func=chip_perturbation, mode="step", params={
            "asset_cfg": SceneEntityCfg("robot"), "max_force_n": 40.0 if paper_forces else 20.0,
            "max_displacement_m": None if paper_forces else 0.15, "duration_s": (1.0, 3.0), "rest_s": (0.0, 2.0),
            "max_compliance": 0.05, "use_compliance": use_compliance})
    actor = cfg.observations["actor"].terms
    actor.pop("command")
    if perturb:
        actor["chip_goal"] = ObservationTermCfg(func=chip_hindsight_3point_b,
                                                params={"command_name": "motion", "event_name": ev})
        actor["chip_compliance"] = ObservationTermCfg(func=chip_compliance, params={"event_name": ev})
        cfg.observations["critic"].terms["chip_force"] = ObservationTermCfg(
            func=chip_force_b, params={"command_name": "motion", "event_name": ev})
    else:  # no perturbation: the same goal term with no force reads the plain reference
        cfg.events[ev] = EventTermCfg(func=chip_perturbation, mode="step", params={
            "asset_cfg": SceneEntityCfg("robot"), "max_force_n": 0.0, "use_compliance": False})
        actor["chip_goal"] = ObservationTermCfg(func=chip_hindsight_3point_b,
                                                params={"command_name": "motion", "event_name": ev})
        actor["chip_compliance"] = ObservationTermCfg(func=chip_compliance, params={"event_name": ev})
    actor["lower_body_ref"] = ObservationTermCfg(func=lower_body_reference, params={"command_name": "motion"})
    for k in ("joint_pos", "joint_vel", "actions", "base_ang_vel"):
        actor[k].history_length = HISTORY
    return cfg


def synthetic_motion_npz(path: str | Path, seconds: float = 4.0, fps: int = 50) -> Path:
    """A standing G1 motion with swinging arms in mjlab's motion-file format (for CPU smoke tests).

    Bodies are the robot spec's bodies in model order without the world body (mjlab's entity order;
    the smoke test checks it against the env's reset state)."""
    import mujoco
    from mjlab.asset_zoo.robots.unitree_g1 import g1_constants as g

    m = g.get_spec().compile()
    d = mujoco.MjData(m)
    kf = g.KNEES_BENT_KEYFRAME
    import re

    names = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    q0 = np.array([next((v for e, v in kf.joint_pos.items() if re.fullmatch(e, n)), 0.0) for n in names])
    n = int(seconds * fps)
    t = np.arange(n) / fps
    arm = np.array([1.0 if "shoulder_pitch" in nm or "elbow" in nm else 0.0 for nm in names])
    jp = q0[None] + 0.3 * np.sin(2 * math.pi * 0.5 * t)[:, None] * arm[None]
    jv = np.gradient(jp, 1.0 / fps, axis=0)
    log = {k: [] for k in ("body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")}
    for k in range(n):
        d.qpos[:3], d.qpos[3:7], d.qpos[7:] = kf.pos, (1, 0, 0, 0), jp[k]
        d.qvel[:] = 0.0
        d.qvel[6:] = jv[k]
        mujoco.mj_forward(m, d)
        v = np.zeros((m.nbody - 1, 6))
        for b in range(1, m.nbody):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, v[b - 1], 0)
        log["body_pos_w"].append(d.xpos[1:].copy())
        log["body_quat_w"].append(d.xquat[1:].copy())
        log["body_ang_vel_w"].append(v[:, :3])
        log["body_lin_vel_w"].append(v[:, 3:])
    path = Path(path)
    np.savez(path, fps=[fps], joint_pos=jp, joint_vel=jv, **{k: np.array(x) for k, x in log.items()})
    return path


def smoke_test(num_envs: int = 4, steps: int = 5, device: str = "cpu", workdir: str | Path = ".") -> dict:
    """Build the CHIP tracking env on CPU, step it with random actions; return shapes and checks."""
    from mjlab.envs import ManagerBasedRlEnv

    motion = synthetic_motion_npz(Path(workdir) / "chip_smoke_motion.npz")
    cfg = chip_tracking_env_cfg(str(motion), num_envs=num_envs)
    cfg.commands["motion"].sampling_mode = "start"
    cfg.commands["motion"].pose_range = {}
    cfg.commands["motion"].velocity_range = {}
    cfg.commands["motion"].joint_position_range = (0.0, 0.0)
    env = ManagerBasedRlEnv(cfg, device=device)
    obs, _ = env.reset()
    cmd = env.command_manager.get_term("motion")
    body_err = float((cmd.robot_body_pos_w - cmd.body_pos_w).norm(dim=-1).max())  # motion-file body order
    chip = _chip(env, "chip_perturbation")
    max_force, rewards = 0.0, []
    for _ in range(steps):
        a = 0.1 * torch.randn(num_envs, env.action_manager.total_action_dim, device=device)
        obs, rew, *_ = env.step(a)
        max_force = max(max_force, float(chip.force_w.norm(dim=-1).max()))
        rewards.append(float(rew.mean()))
    out = {"actor_obs": tuple(obs["actor"].shape), "critic_obs": tuple(obs["critic"].shape),
           "reset_body_err_m": body_err, "max_force_n": max_force, "mean_reward": float(np.mean(rewards)),
           "finite": bool(torch.isfinite(obs["actor"]).all())}
    env.close()
    return out


def register() -> None:
    """Register :data:`TASK_ID` with mjlab (motion file from mjlab's ``--motion-file`` / registry flow)."""
    from mjlab.tasks.registry import register_mjlab_task
    from mjlab.tasks.tracking.config.g1.rl_cfg import unitree_g1_tracking_ppo_runner_cfg
    from mjlab.tasks.tracking.rl import MotionTrackingOnPolicyRunner

    register_mjlab_task(task_id=TASK_ID, env_cfg=chip_tracking_env_cfg(""), play_env_cfg=chip_tracking_env_cfg("", play=True),
                        rl_cfg=unitree_g1_tracking_ppo_runner_cfg(), runner_cls=MotionTrackingOnPolicyRunner)


def train_on_gpu(motion_file: str, num_envs: int = 4096, mode: str = "chip", max_iterations: int | None = None,
                 paper_forces: bool = False) -> None:
    """mjlab's rsl_rl training of the CHIP task (``mode``: chip | falcon | noperturb), via mjlab's launcher.

    ``paper_forces``: the paper's U(0, 40) N peaks instead of the displacement-capped 20 N schedule."""
    from mjlab.scripts.train import TrainConfig, launch_training
    from mjlab.tasks.tracking.config.g1.rl_cfg import unitree_g1_tracking_ppo_runner_cfg

    if mode not in ("chip", "falcon", "noperturb"):
        raise ValueError(f"unknown mode {mode!r}; modes are: chip, falcon, noperturb")
    register()
    env_cfg = chip_tracking_env_cfg(motion_file, num_envs, use_compliance=mode == "chip", perturb=mode != "noperturb",
                                    paper_forces=paper_forces)
    agent = unitree_g1_tracking_ppo_runner_cfg()
    agent.experiment_name = f"g1_chip_{mode}"
    if max_iterations is not None:
        agent.max_iterations = max_iterations
    launch_training(TASK_ID, TrainConfig(env=env_cfg, agent=agent))


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(description="CHIP mjlab task: CPU smoke test (default) or GPU training")
    ap.add_argument("command", nargs="?", choices=("smoke", "train"), default="smoke")
    ap.add_argument("--num-envs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5, help="smoke: env steps")
    ap.add_argument("--workdir", default="runs/chip")
    ap.add_argument("--motion-file", help="train: mjlab motion .npz")
    ap.add_argument("--mode", default="chip", help="train: chip | falcon | noperturb")
    ap.add_argument("--max-iterations", type=int)
    ap.add_argument("--paper-forces", action="store_true", help="train: the paper's U(0, 40) N (no displacement cap)")
    a = ap.parse_args()
    if a.command == "train":
        if not a.motion_file:
            ap.error("train needs --motion-file")
        train_on_gpu(a.motion_file, a.num_envs, a.mode, a.max_iterations, a.paper_forces)
    else:
        Path(a.workdir).mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(1)
        print(json.dumps(smoke_test(a.num_envs, a.steps, workdir=a.workdir)))
