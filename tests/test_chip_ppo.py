"""PPO of the CHIP upper body: rsl_rl's adaptive learning rate and the bounded policy std."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from chip_vla.chip.env import CRITIC_EXTRA
from chip_vla.chip.ppo import ActorCritic, PPOConfig, RolloutBuffer, adaptive_lr, ppo_update
from chip_vla.runtime.control.sonic_layout import ObsLayout


def test_adaptive_lr_schedule():
    assert adaptive_lr(1e-3, kl=0.05, desired_kl=0.01) == pytest.approx(1e-3 / 1.5)  # too large a step
    assert adaptive_lr(1e-3, kl=0.001, desired_kl=0.01) == pytest.approx(1.5e-3)  # too timid
    assert adaptive_lr(1e-3, kl=0.012, desired_kl=0.01) == 1e-3  # in the band
    assert adaptive_lr(1.2e-5, kl=1.0, desired_kl=0.01) == 1e-5  # bounded below
    assert adaptive_lr(9e-3, kl=1e-6, desired_kl=0.01) == 1e-2  # and above


def synthetic_buffer(ac: ActorCritic, T: int = 8, E: int = 32, seed: int = 0) -> RolloutBuffer:
    """A rollout of the current policy on random observations with random rewards."""
    g = torch.Generator().manual_seed(seed)
    D = ObsLayout().size
    buf = RolloutBuffer(T, E, D, CRITIC_EXTRA, 17)
    buf.obs = torch.randn(T, E, D, generator=g)
    buf.extra = torch.randn(T, E, CRITIC_EXTRA, generator=g)
    with torch.no_grad():
        for t in range(T):
            d = ac.dist(buf.obs[t])
            buf.act[t] = d.sample()
            buf.logp[t] = d.log_prob(buf.act[t]).sum(-1)
            buf.mu[t], buf.sigma[t] = d.mean, d.stddev
            buf.val[t] = ac.value(buf.obs[t], buf.extra[t])
        buf.rew = torch.randn(T, E, generator=g) * 5.0
        buf.compute_gae(torch.zeros(E), 0.97, 0.95)
    return buf


@pytest.mark.parametrize("lr0, lowers", [(5e-2, True), (1e-6, False)])
def test_ppo_update_adapts_the_step_to_the_kl(lr0: float, lowers: bool):
    """A huge step (KL >> 0.01) makes the update lower its lr; a timid one raises it."""
    torch.manual_seed(0)
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=(32,), init_std=0.3)
    ac.update_normalizers(torch.randn(64, ObsLayout().size), torch.randn(64, CRITIC_EXTRA))
    cfg = dataclasses.replace(PPOConfig(), lr=lr0, desired_kl=0.01, epochs=2, minibatches=2)
    opt = torch.optim.Adam(ac.parameters(), lr=lr0)
    stats = ppo_update(ac, opt, synthetic_buffer(ac), cfg, torch.Generator().manual_seed(1))
    if lowers:
        assert stats["kl"] > 2 * cfg.desired_kl and stats["lr"] < lr0
    else:
        assert stats["kl"] < cfg.desired_kl / 2 and stats["lr"] > lr0
    fixed = dataclasses.replace(cfg, desired_kl=None)  # the schedule off: lr unchanged
    opt = torch.optim.Adam(ac.parameters(), lr=lr0)
    assert ppo_update(ac, opt, synthetic_buffer(ac, seed=2), fixed, torch.Generator())["lr"] == lr0


def test_policy_std_is_bounded():
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=(8,), init_std=0.3, std_bounds=(0.05, 0.5))
    with torch.no_grad():
        ac.log_std.fill_(3.0)  # e^3 = 20
    assert float(ac.dist(torch.zeros(2, ObsLayout().size)).stddev.detach().max()) == pytest.approx(0.5)
    assert PPOConfig().entropy_coef == 0.0 and PPOConfig().desired_kl == 0.01
    assert PPOConfig().steps_per_env * 64 >= 4096  # >= 4,096 samples per iteration with the default 64 envs


def test_baselines_do_not_read_the_compliance_command():
    """FALCON / no-perturbation actors (trained at 1/k = 0) give the same actions whatever 1/k is commanded;
    the CHIP actor with the bilinear term does not."""
    torch.manual_seed(0)
    obs = torch.randn(4, ObsLayout().size)
    obs_c = obs.clone()
    obs_c[:, 21:23] = 0.5  # 10 x 1/k = 0.05 m/N on both hands
    base = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=(8,), compliance_head=True, reads_compliance=False)
    torch.testing.assert_close(base.act_mean(obs), base.act_mean(obs_c))
    chip = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=(8,), compliance_head=True)
    assert (chip.act_mean(obs) - chip.act_mean(obs_c)).abs().max() > 1e-3
