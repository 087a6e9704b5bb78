"""Train a CHIP (or baseline) upper-body policy with PPO; resumable, with a progress bar and a curve.

    OMP_NUM_THREADS=1 nice -n 15 python -m chip_vla.chip.train --mode chip --minutes 25 --out runs/chip/chip

A run directory holds ``ckpt.pt`` (model, optimiser, iteration, curve; rewritten every
``--save-every`` iterations and at the end), ``curve.json``, ``curve.png`` and ``config.json``.
Running the same command again resumes from ``ckpt.pt``; ``--minutes`` is the budget of *this*
invocation, ``--iterations`` a cap on the total.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from chip_vla.chip.curves import plot_run_curve
from chip_vla.chip.distill import probe_slope
from chip_vla.chip.env import CRITIC_EXTRA, MODES, ChipEnv, EnvConfig
from chip_vla.chip.ppo import ActorCritic, PPOConfig, RolloutBuffer, ppo_update


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    iterations: int = 100_000  # cap on the total iterations
    minutes: float = 25.0  # wall-clock budget of one invocation [min]
    save_every: int = 25  # iterations between checkpoints
    seed: int = 0
    probe_every: int = 100  # iterations between Hooke-slope probes (chip_vla.chip.distill.probe_slope; 0: never)
    init: str | None = None  # checkpoint whose actor (+ its input normaliser, frozen) starts the run; fresh critic


@dataclass
class TrainResult:
    iterations: int
    env_steps: int
    wall_s: float
    curve: list[dict]


def policy_from_checkpoint(path: str | Path) -> tuple[ActorCritic, dict]:
    """The ActorCritic and the saved config dict of a checkpoint."""
    ck = torch.load(path, map_location="cpu", weights_only=True)
    config = json.loads(ck["config"]) if isinstance(ck["config"], str) else ck["config"]
    ppo = config["ppo"]
    # a baseline trained at 1/k = 0 (falcon, noperturb) does not read the command (see ActorCritic)
    reads = bool(ppo.get("reads_compliance", config.get("env", {}).get("mode", "chip") == "chip"))
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=tuple(ppo["hidden"]), init_std=ppo["init_std"],
                     compliance_head=bool(ppo.get("compliance_head", False)), reads_compliance=reads)
    ac.load_state_dict(ck["model"])
    return ac.eval(), config


def plot_curve(curve: list[dict], path: Path, title: str) -> None:
    plot_run_curve(curve, path, title, [("reward", "reward per step (x dt)", 1.0, "line"),
                                         ("point_err_m", "3-point error vs reference [cm]", 100.0, "line")])


def train(cfg: TrainConfig, out: str | Path, progress: bool = True) -> TrainResult:
    """Run (or resume) PPO into ``out``; stops at ``cfg.minutes`` or ``cfg.iterations``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    env = ChipEnv(dataclasses.replace(cfg.env, seed=cfg.seed))
    p = cfg.ppo
    head = False
    if cfg.init:  # the warm start's widths (for both networks) and actor head
        init_ppo = policy_from_checkpoint(cfg.init)[1]["ppo"]
        p = dataclasses.replace(p, hidden=tuple(init_ppo["hidden"]))
        head = bool(init_ppo.get("compliance_head", False))
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=p.hidden, init_std=p.init_std, std_bounds=p.std_bounds,
                     compliance_head=head, reads_compliance=cfg.env.mode == "chip")
    opt = torch.optim.Adam(ac.parameters(), lr=p.lr)
    it, env_steps, curve = 0, 0, []
    ck_path = out / "ckpt.pt"
    if ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=True)
        ac.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        it, env_steps, curve = ck["iteration"], ck["env_steps"], ck["curve"]
    cfg_dict = dataclasses.asdict(dataclasses.replace(cfg, ppo=p))
    cfg_dict["ppo"]["compliance_head"] = head
    cfg_dict["ppo"]["reads_compliance"] = cfg.env.mode == "chip"
    (out / "config.json").write_text(json.dumps(cfg_dict, indent=1))

    def save() -> None:
        tmp = ck_path.with_suffix(".tmp")
        torch.save({"model": ac.state_dict(), "opt": opt.state_dict(), "iteration": it, "env_steps": env_steps,
                    "curve": curve, "config": cfg_dict}, tmp)
        tmp.replace(ck_path)
        (out / "curve.json").write_text(json.dumps(curve))
        plot_curve(curve, out / "curve.png", f"{cfg.env.mode}: PPO, {cfg.env.num_envs} envs")

    E, T = env.E, p.steps_per_env
    buf = RolloutBuffer(T, E, env.layout.size, CRITIC_EXTRA, 17)
    gen = torch.Generator().manual_seed(cfg.seed + it)
    obs = torch.as_tensor(env.observe())
    extra = torch.as_tensor(env.critic_extra)
    if it == 0 and cfg.init:
        start, _ = policy_from_checkpoint(cfg.init)
        ac.actor.load_state_dict(start.actor.state_dict())
        ac.actor_norm.load_state_dict(start.actor_norm.state_dict())
        if start.compliance_head is not None:
            ac.compliance_head.load_state_dict(start.compliance_head.state_dict())
        ac.update_normalizers(obs, extra, actor=False)
    elif it == 0:
        ac.update_normalizers(obs, extra)
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(cfg.minutes * 60), unit="s", desc=f"{cfg.env.mode} it {it}", mininterval=5.0)
    last_t = t0
    while it < cfg.iterations and time.time() - t0 < cfg.minutes * 60:
        err_sum, rew_sum = 0.0, 0.0
        with torch.no_grad():
            for t in range(T):
                dist = ac.dist(obs)
                a = dist.sample()
                buf.obs[t], buf.extra[t], buf.act[t] = obs, extra, a
                buf.logp[t] = dist.log_prob(a).sum(-1)
                buf.mu[t], buf.sigma[t] = dist.mean, dist.stddev
                buf.val[t] = ac.value(obs, extra)
                o, r, term, trunc, info = env.step(a.numpy())
                r_t = torch.as_tensor(r, dtype=torch.float32)
                if trunc.any():  # time-limit: bootstrap with the value of the pre-reset state's successor
                    r_t = r_t + p.gamma * torch.as_tensor(trunc, dtype=torch.float32) * buf.val[t]
                buf.rew[t] = r_t
                buf.done[t] = torch.as_tensor(term | trunc, dtype=torch.float32)
                obs, extra = torch.as_tensor(o), torch.as_tensor(env.critic_extra)
                err_sum += float(info["point_err"].mean())
                rew_sum += float(r.mean())
            buf.compute_gae(ac.value(obs, extra), p.gamma, p.lam)
        stats = ppo_update(ac, opt, buf, p, gen)
        # normalisers move between iterations only, so the stored action means stay exact in the update
        ac.update_normalizers(buf.obs.reshape(T * E, -1), buf.extra.reshape(T * E, -1), actor=not cfg.init)
        it += 1
        env_steps += T * E
        curve.append({"iteration": it, "env_steps": env_steps, "reward": rew_sum / T, "point_err_m": err_sum / T,
                      "std": float(ac.log_std.detach().exp().clamp(*ac.std_bounds).mean()), **stats})
        if cfg.probe_every and it % cfg.probe_every == 0:
            curve[-1].update(probe_slope(ac))
        if it % cfg.save_every == 0:
            save()
        now = time.time()
        if bar is not None:
            bar.set_description(f"{cfg.env.mode} it {it} err {100 * err_sum / T:.1f} cm r {rew_sum / T:.3f}", refresh=False)
            bar.update(int(now - last_t))
            last_t += int(now - last_t)
    save()
    if bar is not None:
        bar.close()
    return TrainResult(it, env_steps, time.time() - t0, curve)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=MODES, default="chip")
    ap.add_argument("--out", required=True, help="run directory (resumed when it holds ckpt.pt)")
    ap.add_argument("--minutes", type=float, default=25.0, help="wall-clock budget of this invocation")
    ap.add_argument("--iterations", type=int, default=100_000, help="cap on total iterations")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--steps-per-env", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", help="start the actor from this checkpoint (e.g. a distill run's ckpt.pt); "
                                   "fresh critic, the actor's input normaliser kept frozen")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = TrainConfig(env=EnvConfig(num_envs=a.num_envs, mode=a.mode),
                      ppo=PPOConfig(steps_per_env=a.steps_per_env), iterations=a.iterations, minutes=a.minutes,
                      seed=a.seed, init=a.init)
    r = train(cfg, a.out, progress=not a.no_progress)
    print(json.dumps({"mode": a.mode, "iterations": r.iterations, "env_steps": r.env_steps,
                      "wall_s": round(r.wall_s, 1), "final": r.curve[-1] if r.curve else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
