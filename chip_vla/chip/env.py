"""Batched plain-MuJoCo CHIP environment: the fixed-base G1 upper body tracks 3-point references.

One :class:`ChipEnv` steps ``num_envs`` ``MjData`` of one shared model in a Python loop (one
``mj_step(nstep=decimation)`` call per env per policy step; ~40 k physics steps/s per core here).

Per policy step (50 Hz):

1. the action ``a`` (E, 17) becomes joint targets ``q* = default + scale clip(a, +-20)`` on SONIC's PD;
2. the force schedule's forces for this period act at the wrist 3-point sites (``xfrc_applied`` on
   the wrist bodies with the lever-arm torque), then ``decimation`` physics steps;
3. the reward compares the new state with the **unmodified reference** at the new time
   (:func:`tracking_reward` never sees the compliance or the hindsight goal);
4. the next observation is built in the runtime's SONIC layout (957 floats, see
   :mod:`chip_vla.runtime.control.sonic_layout`): the 3-point goal there is the reference's next frame with
   the wrist positions replaced by the hindsight goal ``g - c R^T f`` for the force about to act.

Modes (the paper's Tab. I): ``chip`` (forces, sampled compliance, hindsight goal, compliance observed),
``falcon`` (forces, compliance fixed at 0: the goal is the reference, the policy must resist) and
``noperturb`` (no forces, compliance 0). The critic additionally gets the true force (root frame) and
the unmodified wrist reference (``critic_extra``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from chip_vla.chip.hindsight import hindsight_goal
from chip_vla.chip.perturbation import ComplianceConfig, ForceSchedule, ForceScheduleConfig
from chip_vla.chip.reference import ReferenceConfig, ReferenceLibrary, build_library
from chip_vla.chip.upper_body import UpperBody, apply_wrist_forces, build_upper_body, three_point_root
from chip_vla.layout import NUM_JOINTS
from chip_vla.rotations import matrix_to_quat
from chip_vla.runtime.control.learned_controller import COMPLIANCE_OBS_SCALE, SONIC_POINT_ORDER
from chip_vla.runtime.control.sonic_layout import HISTORY, ObsLayout, order_maps

MODES = ("chip", "falcon", "noperturb")
ACTION_CLIP = 20.0  # = LearnedControllerConfig.action_clip
BASE_HEIGHT_OBS = 0.74  # BaseCommand's default height [m]; constant for the fixed base
CRITIC_EXTRA = 15  # true force per hand in the root frame / 40 N (6) + unmodified 3-point positions (9)


@dataclass(frozen=True)
class RewardConfig:
    """Tracking rewards on the reference (paper Tab. rl_rewards; joint terms stand in for body links)."""

    w_point_pos: float = 1.0  # exp(-||p - p_ref||^2 / s^2), per point (or of the 3-point mean: per_point False)
    sigma_point_pos: float = 0.15  # [m] (the paper: 0.3 on its mean)
    per_point: bool = True  # one exp per point, averaged: one hand's large error keeps the other's signal
    w_point_ori: float = 1.0  # exp(-mean angle(R, R_ref)^2 / s^2)
    sigma_point_ori: float = 0.4  # [rad]
    w_joint_pos: float = 1.0  # exp(-mean (q - q_ref)^2 / s^2)
    sigma_joint_pos: float = 0.3  # [rad]
    w_joint_vel: float = 0.5  # exp(-mean (dq - dq_ref)^2 / s^2)
    sigma_joint_vel: float = 2.0  # [rad/s]
    w_action_rate: float = -0.01  # ||a_t - a_{t-1}||^2 (paper -0.1 over 29 joints; raw actions here are larger)
    w_joint_limit: float = -1.0  # number of joints outside the soft limits (paper -10 on hard limits)
    soft_limit: float = 0.98  # fraction of the joint range


@dataclass(frozen=True)
class EnvConfig:
    """The small-scale CHIP environment."""

    num_envs: int = 64
    mode: str = "chip"  # chip | falcon | noperturb
    decimation: int = 4  # physics steps per policy step (dt 0.005 -> 50 Hz)
    episode_s: float = 10.0  # [s] (<= reference clip length)
    init_noise: float = 0.05  # joint noise at reset [rad]
    force: ForceScheduleConfig = field(default_factory=ForceScheduleConfig)
    compliance: ComplianceConfig = field(default_factory=ComplianceConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"EnvConfig.mode {self.mode!r} is unknown; modes are: {', '.join(MODES)}")
        if self.episode_s > self.reference.clip_s:
            raise ValueError(f"EnvConfig.episode_s ({self.episode_s}) must be <= reference.clip_s "
                             f"({self.reference.clip_s})")


def rotation_angles(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Angle [rad] between rotation stacks (..., 3, 3)."""
    tr = np.einsum("...ij,...ij->...", R, R_ref)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def tracking_reward(cfg: RewardConfig, q: np.ndarray, dq: np.ndarray, pos: np.ndarray, rot: np.ndarray,
                    q_ref: np.ndarray, dq_ref: np.ndarray, pos_ref: np.ndarray, rot_ref: np.ndarray,
                    action: np.ndarray, last_action: np.ndarray, q_lower: np.ndarray,
                    q_upper: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-env reward (E,) and its terms, from the state and the **unmodified** reference only."""
    e_pos_i = np.sum((pos - pos_ref) ** 2, -1)  # (E, 3)
    e_ori = np.mean(rotation_angles(rot, rot_ref) ** 2, -1)
    e_q = np.mean((q - q_ref) ** 2, -1)
    e_dq = np.mean((dq - dq_ref) ** 2, -1)
    mid, half = (q_upper + q_lower) / 2, (q_upper - q_lower) / 2 * cfg.soft_limit
    terms = {
        "point_pos": cfg.w_point_pos * (np.mean(np.exp(-e_pos_i / cfg.sigma_point_pos**2), -1) if cfg.per_point
                                        else np.exp(-np.mean(e_pos_i, -1) / cfg.sigma_point_pos**2)),
        "point_ori": cfg.w_point_ori * np.exp(-e_ori / cfg.sigma_point_ori**2),
        "joint_pos": cfg.w_joint_pos * np.exp(-e_q / cfg.sigma_joint_pos**2),
        "joint_vel": cfg.w_joint_vel * np.exp(-e_dq / cfg.sigma_joint_vel**2),
        "action_rate": cfg.w_action_rate * np.sum((action - last_action) ** 2, -1),
        "joint_limit": cfg.w_joint_limit * np.sum(np.abs(q - mid) > half, -1),
    }
    return sum(terms.values()), terms


class ChipEnv:
    """``num_envs`` fixed-base upper bodies; observations in the SONIC layout (E, 957)."""

    def __init__(self, cfg: EnvConfig, library: ReferenceLibrary | None = None, ub: UpperBody | None = None) -> None:
        self.cfg = cfg
        self.ub = ub or build_upper_body()
        self.lib = library or build_library(self.ub, cfg.reference)
        self.E = cfg.num_envs
        self.dt = self.ub.model.opt.timestep * cfg.decimation
        self.max_steps = int(round(cfg.episode_s / self.dt))
        self.rng = np.random.default_rng(cfg.seed + 1)
        self.data = [mujoco.MjData(self.ub.model) for _ in range(self.E)]
        self.forces = ForceSchedule(cfg.force, self.E, 2, seed=cfg.seed + 2, enabled=cfg.mode != "noperturb",
                                    compliance_cfg=cfg.compliance if cfg.mode == "chip" else None)
        self.layout = ObsLayout()
        self.sl = self.layout.offsets()
        _, self.m2i = order_maps()
        # IsaacLab-order slots of the 17 upper joints: hist_isaac[p] = values_mujoco[m2i[p]]
        self.upper_isaac = np.array([p for p in range(NUM_JOINTS) if self.m2i[p] >= 12])
        self.upper_of_isaac = self.m2i[self.upper_isaac] - 12  # upper index feeding each of those slots
        E = self.E
        self.clip = np.zeros(E, int)
        self.t = np.zeros(E, int)  # frame index of the state
        self.ep_steps = np.zeros(E, int)
        self.force_next = np.zeros((E, 2, 3))  # forces acting during the coming period [N], world
        self.action = np.zeros((E, 17))
        self.last_action = np.zeros((E, 17))
        self.q = np.zeros((E, 17))
        self.dq = np.zeros((E, 17))
        self.pos = np.zeros((E, 3, 3))
        self.rot = np.zeros((E, 3, 3, 3))
        self.R_root = np.zeros((E, 3, 3))
        self.hist = {k: np.zeros((E, HISTORY, NUM_JOINTS)) for k in ("jpos", "jvel", "act")}
        self.goal_obs = np.zeros((E, 3, 3))  # observed goal (hindsight) POINTS order, root frame
        self.reset_all()

    # ------------------------------------------------------------------ state
    def _read(self, i: int) -> None:
        d, ub = self.data[i], self.ub
        self.q[i] = d.qpos[ub.qpos_adr]
        self.dq[i] = d.qvel[ub.dof_adr]
        self.pos[i], self.rot[i] = three_point_root(ub, d)
        self.R_root[i] = d.xmat[ub.root_body].reshape(3, 3)

    def _frame(self, name: str, E: np.ndarray) -> np.ndarray:
        """This step's 29-joint IsaacLab-order frame of a history term for envs ``E``."""
        out = np.zeros((len(E), NUM_JOINTS))
        src = {"jpos": self.q[E] - self.ub.default_q, "jvel": self.dq[E], "act": self.last_action[E]}[name]
        out[:, self.upper_isaac] = src[:, self.upper_of_isaac]
        return out

    def reset(self, envs: np.ndarray) -> None:
        """Reset the envs of the bool mask ``envs`` to a random clip's first frame (plus noise)."""
        idx = np.flatnonzero(envs)
        if idx.size == 0:
            return
        ub = self.ub
        self.clip[idx] = self.rng.integers(0, self.lib.q.shape[0], idx.size)
        self.t[idx] = 0
        self.ep_steps[idx] = 0
        for i in idx:
            d = self.data[i]
            mujoco.mj_resetData(ub.model, d)
            q0 = self.lib.q[self.clip[i], 0] + self.rng.normal(0, self.cfg.init_noise, 17)
            d.qpos[ub.qpos_adr] = np.clip(q0, ub.q_lower, ub.q_upper)
            mujoco.mj_forward(ub.model, d)
            self._read(i)
        self.action[idx] = 0.0
        self.last_action[idx] = 0.0
        self.forces.reset(envs)  # also resamples their compliance
        for k in self.hist:
            self.hist[k][idx] = self._frame(k, idx)[:, None, :]
        self.hist["act"][idx] = 0.0

    def reset_all(self) -> np.ndarray:
        self.reset(np.ones(self.E, bool))
        # spread episode phases so that resets do not come in lockstep
        self.ep_steps[:] = self.rng.integers(0, self.max_steps, self.E)
        self.t[:] = self.ep_steps
        self._advance_forces()
        return self.observe()

    @property
    def compliance(self) -> np.ndarray:
        """Commanded 1/k per hand (E, 2) [m/N] (the force schedule resamples it at each perturbation start)."""
        return self.forces.compliance

    def _advance_forces(self) -> None:
        self.force_next, _ = self.forces.step(self.dt)

    # ------------------------------------------------------------------ observation
    def reference_frame(self, offset: int = 0) -> tuple[np.ndarray, ...]:
        """(q, dq, pos, rot) of each env's reference at frame ``t + offset`` (clamped to the clip)."""
        k = np.minimum(self.t + offset, self.lib.num_frames - 1)
        return self.lib.q[self.clip, k], self.lib.dq[self.clip, k], self.lib.pos[self.clip, k], self.lib.rot[self.clip, k]

    def observe(self) -> np.ndarray:
        """SONIC-layout observation (E, 957); also refreshes ``goal_obs`` and ``critic_extra``."""
        _, _, pos_ref, rot_ref = self.reference_frame(1)  # the goal the next reward checks
        goal = pos_ref.copy()
        goal[:, 1:] = hindsight_goal(pos_ref[:, 1:], self.force_next, self.compliance, self.R_root[:, None])
        self.goal_obs = goal
        E, sl, order = self.E, self.sl, list(SONIC_POINT_ORDER)
        obs = np.zeros((E, self.layout.size), np.float32)
        obs[:, sl["vr_3point_local_target"]] = goal[:, order].reshape(E, 9)
        quat = matrix_to_quat(rot_ref[:, order])  # (E, 3, 4)
        quat = quat * np.where(quat[..., :1] < 0, -1.0, 1.0)
        obs[:, sl["vr_3point_local_orn_target"]] = quat.reshape(E, 12)
        obs[:, sl["compliance"]] = COMPLIANCE_OBS_SCALE * self.compliance
        obs[:, sl["base_command"]] = (0.0, 0.0, 0.0, BASE_HEIGHT_OBS)
        obs[:, sl["his_gravity_dir_10frame_step1"]] = np.tile((0.0, 0.0, -1.0), HISTORY)
        obs[:, sl["his_body_joint_positions_10frame_step1"]] = self.hist["jpos"].reshape(E, -1)
        obs[:, sl["his_body_joint_velocities_10frame_step1"]] = self.hist["jvel"].reshape(E, -1)
        obs[:, sl["his_last_actions_10frame_step1"]] = self.hist["act"].reshape(E, -1)
        f_root = np.einsum("eji,ehj->ehi", self.R_root, self.force_next) / 40.0
        self.critic_extra = np.concatenate([f_root.reshape(E, 6), pos_ref.reshape(E, 9)], 1).astype(np.float32)
        return obs

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply actions (E, 17); return (obs, reward, terminated, truncated, info)."""
        ub, m = self.ub, self.ub.model
        a = np.clip(np.asarray(action, float), -ACTION_CLIP, ACTION_CLIP)
        q_target = ub.default_q + ub.action_scale * a
        ctrl = ub.kp * q_target  # tau = kp q* - kp q - kd dq
        for i, d in enumerate(self.data):
            d.ctrl[:] = ctrl[i]
            apply_wrist_forces(ub, d, self.force_next[i])
            mujoco.mj_step(m, d, nstep=self.cfg.decimation)
            self._read(i)
        self.last_action, self.action = self.action, a
        self.t += 1
        self.ep_steps += 1
        q_ref, dq_ref, pos_ref, rot_ref = self.reference_frame(0)
        reward, terms = tracking_reward(self.cfg.reward, self.q, self.dq, self.pos, self.rot, q_ref, dq_ref,
                                        pos_ref, rot_ref, a, self.last_action, ub.q_lower, ub.q_upper)
        err = np.linalg.norm(self.pos - pos_ref, axis=-1)  # (E, 3)
        info = {"terms": terms, "point_err": err}
        # histories: newest frame last (the last action is the one just applied)
        self.last_action = a.copy()
        all_e = np.arange(self.E)
        for k in self.hist:
            self.hist[k] = np.concatenate([self.hist[k][:, 1:], self._frame(k, all_e)[:, None]], 1)
        truncated = self.ep_steps >= self.max_steps
        terminated = ~np.isfinite(self.q).all(-1)
        done = truncated | terminated
        if done.any():
            self.reset(done)
        self._advance_forces()
        return self.observe(), reward * self.dt, terminated, truncated & ~terminated, info
