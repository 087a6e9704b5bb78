"""CHIP env: rewards on the unmodified reference, the hindsight goal in the observation, the baselines'
modes, and the exported ONNX policy running through the runtime's learned-controller path with the
same observation the training env built."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from chip_vla.chip.env import ChipEnv, EnvConfig, tracking_reward
from chip_vla.chip.hindsight import hindsight_goal
from chip_vla.chip.ppo import ActorCritic, actor_indices
from chip_vla.chip.reference import ReferenceConfig
from chip_vla.chip.upper_body import UPPER
from chip_vla.runtime.control.learned_controller import LearnedController
from chip_vla.runtime.control.sonic_layout import ObsLayout, order_maps
from chip_vla.runtime.control.types import ControlInput, Proprio, ThreePoint

SMALL = ReferenceConfig(num_clips=4, clip_s=2.0)


def small_env(mode: str = "chip", n: int = 3, seed: int = 0) -> ChipEnv:
    return ChipEnv(EnvConfig(num_envs=n, mode=mode, episode_s=2.0, reference=SMALL, seed=seed))


def wrist_goal_obs(env: ChipEnv, obs: np.ndarray) -> np.ndarray:
    """(E, 2, 3) [left, right] wrist goal positions read back from the SONIC layout."""
    return obs[:, ObsLayout().offsets()["vr_3point_local_target"]].reshape(-1, 3, 3)[:, :2]


def test_observed_goal_is_the_hindsight_goal():
    env = small_env("chip")
    env.compliance[:] = 0.03
    env.force_next[:] = np.array([12.0, -5.0, 3.0])
    obs = env.observe()
    _, _, pos_ref, _ = env.reference_frame(1)
    want = hindsight_goal(pos_ref[:, 1:], env.force_next, env.compliance, env.R_root[:, None])
    np.testing.assert_allclose(wrist_goal_obs(env, obs), want, atol=1e-6)
    assert np.abs(want - pos_ref[:, 1:]).max() > 0.3  # the shift is visible (0.03 * 12 N = 0.36 m)
    np.testing.assert_allclose(env.critic_extra[:, :6].reshape(-1, 2, 3) * 40.0, env.force_next, atol=1e-5)


def test_rewards_use_the_unmodified_reference():
    """Same physics (same seed, same actions), different compliance: equal rewards, different goals."""
    a, b = small_env("chip", seed=5), small_env("chip", seed=5)
    b.compliance[:] = a.compliance + 0.02  # changes only what the policy sees
    rng = np.random.default_rng(0)
    for _ in range(30):
        act = rng.normal(0, 0.5, (3, 17))
        oa, ra, *_ = a.step(act)
        b.compliance[:] = a.compliance + 0.02
        ob, rb, *_ = b.step(act)
        np.testing.assert_allclose(ra, rb)
    assert np.abs(a.force_next).max() > 0  # forces were acting
    # and the reward is the tracking reward against the reference frame, not the observed goal
    q_ref, dq_ref, pos_ref, rot_ref = a.reference_frame(0)
    r, _ = tracking_reward(a.cfg.reward, a.q, a.dq, a.pos, a.rot, q_ref, dq_ref, pos_ref, rot_ref, a.action,
                           a.action, a.ub.q_lower, a.ub.q_upper)
    r_goal, _ = tracking_reward(a.cfg.reward, a.q, a.dq, a.pos, a.rot, q_ref, dq_ref,
                                np.concatenate([pos_ref[:, :1], a.goal_obs[:, 1:]], 1), rot_ref, a.action,
                                a.action, a.ub.q_lower, a.ub.q_upper)
    assert not np.allclose(r, r_goal)


def test_baseline_modes():
    fal, nop = small_env("falcon"), small_env("noperturb")
    for _ in range(100):
        fal.step(np.zeros((3, 17)))
        nop.step(np.zeros((3, 17)))
        assert not fal.compliance.any() and not nop.force_next.any()
        _, _, pos_ref, _ = fal.reference_frame(1)
        np.testing.assert_allclose(fal.goal_obs, pos_ref)  # FALCON: goal = reference, must resist
    assert np.abs(fal.force_next).max() > 0 or fal.forces.active.any()
    with pytest.raises(ValueError, match="modes are"):
        EnvConfig(mode="gentle")


def test_actor_reads_the_upper_body_entries():
    idx = actor_indices()
    sl = ObsLayout().offsets()
    assert len(idx) == len(set(idx)) == 23 + 3 * 10 * 17
    _, m2i = order_maps()
    jpos = sl["his_body_joint_positions_10frame_step1"]
    picked = [(i - jpos.start) % 29 for i in idx if jpos.start <= i < jpos.stop]
    assert {int(m2i[p]) for p in picked} == set(range(12, 29))  # waist + arms, never legs


def test_exported_onnx_runs_through_the_learned_controller(tmp_path):
    """The runtime builds the same observation as training, and its joint targets are the env's."""
    from chip_vla.chip.export import export_onnx

    torch.manual_seed(0)
    ac = ActorCritic(init_std=0.5)
    env = small_env("noperturb", n=1)
    for _ in range(3):  # give the normalisers non-trivial statistics
        ac.update_normalizers(torch.as_tensor(env.observe()) + torch.randn(1, 957), torch.randn(1, 15))
        ac.actor_norm.update(torch.randn(8, 533))
    path = export_onnx(ac, tmp_path / "p.onnx")
    ctrl = LearnedController(path)
    i2m, _ = order_maps()
    idx = actor_indices()
    leg = np.array(ctrl.default[:12])

    def proprio() -> Proprio:
        q, dq = np.zeros(29), np.zeros(29)
        q[:12], q[UPPER], dq[UPPER] = leg, env.q[0], env.dq[0]
        return Proprio(q=q, dq=dq, base_pos=np.zeros(3), base_quat=np.array([1.0, 0, 0, 0]),
                       base_linvel=np.zeros(3), base_angvel=np.zeros(3))

    obs = env.observe()
    ctrl.reset(proprio())
    for _ in range(12):
        _, _, pos_ref, rot_ref = env.reference_frame(1)
        cmd = ControlInput(ThreePoint(pos_ref[0], rot_ref[0]), np.zeros(2), np.zeros(2))
        mc = ctrl.step(cmd, proprio())
        assert ctrl.fault is None
        np.testing.assert_allclose(ctrl.diag.obs[0, idx], obs[0, idx], atol=1e-5)
        with torch.no_grad():
            mean = ac.act_mean(torch.as_tensor(obs)).numpy()[0]
        a_upper = ctrl.diag.raw_action[i2m][UPPER]
        np.testing.assert_allclose(a_upper, mean, atol=1e-4)  # ONNX = torch policy
        np.testing.assert_allclose(ctrl.diag.raw_action[i2m][:12], 0.0)  # legs at default
        np.testing.assert_allclose(mc.q[UPPER], env.ub.default_q + env.ub.action_scale * a_upper, atol=1e-9)
        np.testing.assert_allclose(mc.kp[UPPER], env.ub.kp)
        obs, *_ = env.step(a_upper[None])


def test_env_config_validation():
    with pytest.raises(ValueError, match="episode_s"):
        EnvConfig(episode_s=20.0)
    cfg = dataclasses.replace(EnvConfig(), num_envs=2)
    assert cfg.num_envs == 2
