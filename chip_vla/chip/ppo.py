"""A small PPO (clipped surrogate, GAE, adaptive-KL learning rate as in rsl_rl) with a privileged critic.

Both networks read the SONIC-layout observation (B, 957) through a fixed index gather
(:func:`actor_indices`: the 3-point goal, compliance and the 10-frame histories of the 17 upper-body
joint positions, velocities and last actions); the critic also reads ``critic_extra`` (the true
force and the unmodified reference). Running mean/std normalisation is part of each network, so the
exported ONNX takes raw observations.

rsl-rl-lib 5.4 is installed, but its runner wants a TensorDict VecEnv and its own config tree; for a
CPU-only numpy env a 200-line PPO is simpler to read and test (the update mirrors rsl_rl's PPO).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from chip_vla.layout import NUM_JOINTS
from chip_vla.runtime.control.sonic_layout import ObsLayout, order_maps


def actor_indices(layout: ObsLayout | None = None) -> np.ndarray:
    """Observation entries the upper-body actor reads (533 of the 957)."""
    layout = layout or ObsLayout()
    sl = layout.offsets()
    _, m2i = order_maps()
    upper_isaac = np.array([p for p in range(NUM_JOINTS) if m2i[p] >= 12])
    idx = [np.arange(sl[k].start, sl[k].stop) for k in ("vr_3point_local_target", "vr_3point_local_orn_target",
                                                          "compliance")]
    for k in ("his_body_joint_positions_10frame_step1", "his_body_joint_velocities_10frame_step1",
              "his_last_actions_10frame_step1"):
        s = sl[k].start
        idx.append((s + np.arange(10)[:, None] * NUM_JOINTS + upper_isaac[None, :]).reshape(-1))
    return np.concatenate(idx)


class Normalizer(nn.Module):
    """Running mean/std (updated only in training mode via :meth:`update`)."""

    def __init__(self, dim: int, eps: float = 1e-2) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.eps = eps

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        b_mean, b_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        tot = self.count + n
        delta = b_mean - self.mean
        self.mean += delta * n / tot
        self.var = (self.var * self.count + b_var * n + delta**2 * self.count * n / tot) / tot
        self.count = tot

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / torch.sqrt(self.var + self.eps), -10.0, 10.0)


def mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-2], dims[1:-1], strict=True):
        layers += [nn.Linear(a, b), nn.ELU()]
    layers.append(nn.Linear(dims[-2], dims[-1]))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Gaussian actor (17 upper-body actions) and privileged critic over the SONIC observation."""

    def __init__(self, num_actions: int = 17, critic_extra: int = 15, hidden: tuple[int, ...] = (256, 128),
                 init_std: float = 1.0, std_bounds: tuple[float, float] = (1e-3, 10.0),
                 compliance_head: bool = False, reads_compliance: bool = True) -> None:
        super().__init__()
        self.register_buffer("idx", torch.as_tensor(actor_indices(), dtype=torch.long))
        n_in = int(self.idx.numel())
        self.actor_norm = Normalizer(n_in)
        self.critic_norm = Normalizer(n_in + critic_extra)
        self.actor = mlp([n_in, *hidden, num_actions])
        self.critic = mlp([n_in + critic_extra, *hidden, 1])
        self.log_std = nn.Parameter(torch.full((num_actions,), float(np.log(init_std))))
        self.hidden = hidden
        self.std_bounds = std_bounds
        # optional bilinear compliance term: mean = base(z) + sum_h (1/k)_h / 0.05 * head_h(z). Hooke's law makes the
        # target shift linear in 1/k for a given state and force, so the net need not learn the product itself
        self.compliance_head = mlp([n_in, *hidden, 2 * num_actions]) if compliance_head else None
        sl = ObsLayout().offsets()["compliance"]
        self.comp_pos = int(np.flatnonzero(actor_indices() == sl.start)[0])  # where 10 (1/k)_left sits in actor_in
        # reads_compliance False (the FALCON / no-perturbation baselines, trained at 1/k = 0): the commanded 1/k is
        # masked to 0, so a command at deployment cannot push the inputs outside what training saw
        mask = torch.ones(n_in)
        if not reads_compliance:
            mask[self.comp_pos:self.comp_pos + 2] = 0.0
        self.register_buffer("input_mask", mask, persistent=False)
        self.reads_compliance = reads_compliance

    def actor_in(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, self.idx]  # (B, 533)

    def act_mean(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean_from_input(self.actor_in(obs))  # (B, 17)

    def mean_from_input(self, x: torch.Tensor) -> torch.Tensor:
        """Action mean (B, 17) from the gathered actor input (B, 533)."""
        x = x * self.input_mask
        z = self.actor_norm(x)
        mean = self.actor(z)
        if self.compliance_head is not None:
            c = x[:, self.comp_pos:self.comp_pos + 2] / (10.0 * 0.05)  # (B, 2) 1/k / 0.05 in [0, 1]
            h = self.compliance_head(z)  # (B, 2 x 17): left hand's term, then the right's
            n = mean.shape[-1]
            mean = mean + c[:, 0:1] * h[:, :n] + c[:, 1:2] * h[:, n:]
        return mean

    def actor_parameters(self) -> list[nn.Parameter]:
        """The actor's trainable weights (without the std and the critic)."""
        ps = list(self.actor.parameters())
        return ps + (list(self.compliance_head.parameters()) if self.compliance_head is not None else [])

    def value(self, obs: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        return self.critic(self.critic_norm(torch.cat([self.actor_in(obs), extra], 1))).squeeze(-1)  # (B,)

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        std = self.log_std.exp().clamp(*self.std_bounds)
        return torch.distributions.Normal(self.act_mean(obs), std.expand(obs.shape[0], -1))

    def update_normalizers(self, obs: torch.Tensor, extra: torch.Tensor, actor: bool = True) -> None:
        """Update the running statistics (``actor=False``: the critic's only, e.g. for a warm-started actor)."""
        a = self.actor_in(obs)
        if actor:
            self.actor_norm.update(a)
        self.critic_norm.update(torch.cat([a, extra], 1))


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (rsl_rl's defaults where they apply)."""

    steps_per_env: int = 64  # rollout length per iteration (x 64 envs = 4096 samples)
    epochs: int = 5
    minibatches: int = 4
    gamma: float = 0.97
    lam: float = 0.95
    clip: float = 0.2
    lr: float = 3e-4  # initial; moved by the adaptive schedule
    desired_kl: float | None = 0.01  # adaptive learning rate target (rsl_rl's; None: fixed lr)
    entropy_coef: float = 0.0  # issue 9's run: 0.005 let the std grow 0.5 -> 0.74
    value_coef: float = 1.0
    max_grad_norm: float = 1.0
    hidden: tuple[int, ...] = (256, 128)
    init_std: float = 0.3
    std_bounds: tuple[float, float] = (0.05, 0.5)  # the policy std is clamped into this range


class RolloutBuffer:
    def __init__(self, T: int, E: int, obs_dim: int, extra_dim: int, act_dim: int) -> None:
        self.obs = torch.zeros(T, E, obs_dim)
        self.extra = torch.zeros(T, E, extra_dim)
        self.act = torch.zeros(T, E, act_dim)
        self.logp = torch.zeros(T, E)
        self.mu = torch.zeros(T, E, act_dim)
        self.sigma = torch.zeros(T, E, act_dim)
        self.rew = torch.zeros(T, E)
        self.done = torch.zeros(T, E)
        self.val = torch.zeros(T, E)
        self.ret = torch.zeros(T, E)
        self.adv = torch.zeros(T, E)

    def compute_gae(self, last_val: torch.Tensor, gamma: float, lam: float) -> None:
        gae = torch.zeros_like(last_val)
        for t in reversed(range(self.rew.shape[0])):
            nxt = last_val if t == self.rew.shape[0] - 1 else self.val[t + 1]
            nonterm = 1.0 - self.done[t]
            delta = self.rew[t] + gamma * nxt * nonterm - self.val[t]
            gae = delta + gamma * lam * nonterm * gae
            self.adv[t] = gae
        self.ret = self.adv + self.val
        self.adv = (self.adv - self.adv.mean()) / (self.adv.std() + 1e-8)


def adaptive_lr(lr: float, kl: float, desired_kl: float, lo: float = 1e-5, hi: float = 1e-2) -> float:
    """rsl_rl's schedule: lr / 1.5 when the update's KL exceeds 2 x target, x 1.5 below target / 2, in [lo, hi]."""
    if kl > 2.0 * desired_kl:
        return max(lo, lr / 1.5)
    if 0.0 < kl < desired_kl / 2.0:
        return min(hi, lr * 1.5)
    return lr


def ppo_update(ac: ActorCritic, opt: torch.optim.Optimizer, buf: RolloutBuffer, cfg: PPOConfig,
               gen: torch.Generator) -> dict[str, float]:
    """One PPO update over the buffer; adapts the learning rate to ``cfg.desired_kl``."""
    T, E = buf.rew.shape
    n = T * E
    flat = {k: getattr(buf, k).reshape(n, *getattr(buf, k).shape[2:]) for k in
            ("obs", "extra", "act", "logp", "mu", "sigma", "ret", "adv", "val")}
    mb = n // cfg.minibatches
    stats = {"loss_pi": 0.0, "loss_v": 0.0, "kl": 0.0, "entropy": 0.0}
    count = 0
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for k in range(cfg.minibatches):
            ix = perm[k * mb:(k + 1) * mb]
            obs, extra, act = flat["obs"][ix], flat["extra"][ix], flat["act"][ix]
            dist = ac.dist(obs)
            logp = dist.log_prob(act).sum(-1)
            with torch.no_grad():  # KL(old || new) of diagonal Gaussians
                mu0, s0, mu1, s1 = flat["mu"][ix], flat["sigma"][ix], dist.mean, dist.stddev
                kl = (torch.log(s1 / s0) + (s0**2 + (mu0 - mu1) ** 2) / (2 * s1**2) - 0.5).sum(-1).mean()
                if cfg.desired_kl is not None:
                    lr = adaptive_lr(opt.param_groups[0]["lr"], float(kl), cfg.desired_kl)
                    for g in opt.param_groups:
                        g["lr"] = lr
            ratio = torch.exp(logp - flat["logp"][ix])
            adv = flat["adv"][ix]
            loss_pi = -torch.min(ratio * adv, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv).mean()
            v = ac.value(obs, extra)
            v_clip = flat["val"][ix] + (v - flat["val"][ix]).clamp(-cfg.clip, cfg.clip)
            ret = flat["ret"][ix]
            loss_v = torch.max((v - ret) ** 2, (v_clip - ret) ** 2).mean()
            ent = dist.entropy().sum(-1).mean()
            loss = loss_pi + cfg.value_coef * loss_v - cfg.entropy_coef * ent
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(ac.parameters(), cfg.max_grad_norm)
            opt.step()
            stats["loss_pi"] += float(loss_pi.detach())
            stats["loss_v"] += float(loss_v.detach())
            stats["kl"] += float(kl)
            stats["entropy"] += float(ent.detach())
            count += 1
    out = {k: v / count for k, v in stats.items()}
    out["lr"] = opt.param_groups[0]["lr"]
    return out
