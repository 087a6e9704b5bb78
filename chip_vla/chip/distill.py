"""Supervised start: distil the CHIP actor from the analytic Hooke oracle, DAgger-style (issue 20, item 7).

A **departure from the paper**, which trains the controller with PPO only. The teacher is
:func:`~chip_vla.chip.oracle.teacher_actions`: it reads the **true** wrist force (privileged) and
holds the unmodified reference through SONIC's PD with the force and gravity feed-forward — exactly
the response CHIP's hindsight goal asks for (observed goal ``g - c R^T f`` plus ``c R^T f`` is the
reference). The student is the actor of :class:`~chip_vla.chip.ppo.ActorCritic` (the same 533 inputs:
the hindsight goal, 1/k and the 10-frame joint histories; **no force**), so it must estimate the
force from its own joint history, as the PPO policy must. The critic is not trained here (a PPO run
from this start gets a fresh one).

Per iteration: ``num_envs x steps_per_env`` steps of :class:`~chip_vla.chip.env.ChipEnv`; each env
step executes the teacher's action with probability ``beta`` (1 -> 0 over ``beta_iters``) and the
student's otherwise, plus Gaussian noise ``action_noise`` (so the data covers recoveries); every
visited state is labelled with the teacher's action (DAgger: the student's own states). The labels
go into a ring buffer of ``buffer_size`` samples; ``grad_steps`` Adam steps of the mean squared action
error follow. The input normaliser is fitted afresh on the first ``norm_iters`` iterations, then
frozen. The force schedule's displacement cap follows :func:`~chip_vla.chip.perturbation.displacement_curriculum`.

    OMP_NUM_THREADS=1 nice -n 10 python -m chip_vla.chip.distill --mode chip --minutes 20 --out runs/chip/distill_chip

Resumable: the same command continues from ``ckpt.pt`` (the ring buffer is not saved; a resumed run
refills it on the student's states, ``beta`` = 0). ``curve.json`` / ``curve.png``: loss, the
student's action error against the teacher, the 3-point error and, every ``probe_every`` iterations,
the Hooke slope of a small push grid run through the exported ONNX in the runtime's
:class:`~chip_vla.runtime.control.learned_controller.LearnedController`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from chip_vla.chip.curves import plot_run_curve
from chip_vla.chip.env import CRITIC_EXTRA, MODES, ChipEnv, EnvConfig
from chip_vla.chip.oracle import OracleConfig, teacher_actions, teacher_actions_ik
from chip_vla.chip.perturbation import displacement_curriculum
from chip_vla.chip.ppo import ActorCritic


@dataclass(frozen=True)
class DistillConfig:
    """One distillation run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    hidden: tuple[int, ...] = (512, 256, 128)  # actor (and later critic) MLP widths
    compliance_head: bool = True  # the bilinear 1/k term of ActorCritic (False: a plain MLP)
    steps_per_env: int = 32  # env steps per env per iteration
    buffer_size: int = 150_000  # ring buffer of (actor input, teacher action) samples
    batch_size: int = 1024
    grad_steps: int = 24  # Adam steps per iteration
    lr: float = 5e-4
    beta_iters: int = 30  # teacher-execution probability 1 -> 0 over these iterations
    action_noise: float = 0.1  # std of the noise on executed actions [raw action units]
    norm_iters: int = 40  # iterations that update the (fresh) input normaliser
    curriculum: tuple[float, float, int] = (0.05, 0.15, 150)  # d_max start, end [m], iterations
    probe_every: int = 25  # iterations between slope probes (0: never)
    teacher: str = "reference"  # "reference": q_d = the reference joints | "ik": IK from the current joints
    ik_iters: int = 3  # "ik": DLS iterations per label
    iterations: int = 100_000  # cap on the total
    minutes: float = 20.0  # wall-clock budget of one invocation [min]
    save_every: int = 10
    seed: int = 0


def probe_slope(ac: ActorCritic) -> dict:
    """Slope / tracking of a small held-out grid through the exported ONNX (1 pose, right hand, 6 s clip)."""
    from chip_vla.chip.evaluate import EvalConfig, evaluate_onnx
    from chip_vla.chip.export import export_onnx

    cfg = EvalConfig(track_clips=1, track_s=4.0, track_compliances=(0.0,), poses=1, hands=(1,),
                     compliances=(0.0, 0.01, 0.02, 0.05), forces_n=(2.5, 5.0), settle_s=0.6, push_s=1.4)
    with tempfile.TemporaryDirectory() as tmp:
        m = evaluate_onnx(export_onnx(ac, Path(tmp) / "probe.onnx"), cfg)
    return {"probe_slope": m.compliance_slope, "probe_track_m": m.track_pos_err_m,
            "probe_stiff_m": float(np.mean([p["disp_along_m"] for p in m.pushes if p["compliance"] == 0]))}


def plot_distill_curve(curve: list[dict], path: Path, title: str) -> None:
    plot_run_curve(curve, path, title, [("loss", "action MSE vs teacher", 1.0, "log"),
                                         ("point_err_m", "3-point error vs reference [cm]", 100.0, "line"),
                                         ("probe_slope", "Hooke slope (probe grid)", 1.0, "probe")])


def distill(cfg: DistillConfig, out: str | Path, progress: bool = True) -> list[dict]:
    """Run (or resume) the distillation into ``out``; returns the curve."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + 7)
    env = ChipEnv(dataclasses.replace(cfg.env, seed=cfg.seed))
    chip = cfg.env.mode == "chip"  # the baselines train at 1/k = 0: no 1/k term, the command masked
    ac = ActorCritic(critic_extra=CRITIC_EXTRA, hidden=cfg.hidden, init_std=0.3,
                     compliance_head=cfg.compliance_head and chip, reads_compliance=chip)
    opt = torch.optim.Adam(ac.actor_parameters(), lr=cfg.lr)
    it, env_steps, curve = 0, 0, []
    ck_path = out / "ckpt.pt"
    cfg_dict = dataclasses.asdict(cfg)
    # the keys policy_from_checkpoint reads, so export / PPO treat this like a PPO checkpoint
    cfg_dict["ppo"] = {"hidden": list(cfg.hidden), "init_std": 0.3, "compliance_head": cfg.compliance_head and chip,
                       "reads_compliance": chip}
    if ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=True)
        ac.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        it, env_steps, curve = ck["iteration"], ck["env_steps"], json.loads(ck["curve"])
    (out / "config.json").write_text(json.dumps(cfg_dict, indent=1))

    def save() -> None:
        tmp = ck_path.with_suffix(".tmp")
        torch.save({"model": ac.state_dict(), "opt": opt.state_dict(), "iteration": it, "env_steps": env_steps,
                    "curve": json.dumps(curve), "config": json.dumps(cfg_dict)}, tmp)
        tmp.replace(ck_path)
        (out / "curve.json").write_text(json.dumps(curve))
        plot_distill_curve(curve, out / "curve.png", f"{cfg.env.mode}: DAgger from the Hooke oracle")

    E, T, D = env.E, cfg.steps_per_env, int(ac.idx.numel())
    scratch, ik_cfg = mujoco.MjData(env.ub.model), OracleConfig(ik_iters=cfg.ik_iters)
    buf_x = torch.zeros(cfg.buffer_size, D)
    buf_y = torch.zeros(cfg.buffer_size, 17)
    n_buf, head = 0, 0
    resumed = it > 0
    obs = env.observe()
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(cfg.minutes * 60), unit="s", desc=f"distill {cfg.env.mode} it {it}", mininterval=5.0)
    last_t = t0
    while it < cfg.iterations and time.time() - t0 < cfg.minutes * 60:
        start, end, n_cur = cfg.curriculum
        env.forces.set_max_displacement(displacement_curriculum(it / max(n_cur, 1), start, end))
        beta = 0.0 if resumed else max(0.0, 1.0 - it / max(cfg.beta_iters, 1))
        xs, ys, err_sum = [], [], 0.0
        for _ in range(T):
            q_ref, dq_ref, pos_ref, rot_ref = env.reference_frame(1)
            if cfg.teacher == "ik":
                a_t = teacher_actions_ik(env.ub, env.data, scratch, pos_ref, rot_ref, dq_ref, env.force_next, ik_cfg)
            else:
                a_t = teacher_actions(env.ub, env.data, q_ref, dq_ref, env.force_next)  # (E, 17) privileged
            obs_t = torch.as_tensor(obs)
            with torch.no_grad():
                a_s = ac.act_mean(obs_t).numpy()
            use_t = rng.random(E) < beta
            a = np.where(use_t[:, None], a_t, a_s) + rng.normal(0.0, cfg.action_noise, a_s.shape)
            xs.append(ac.actor_in(obs_t))
            ys.append(torch.as_tensor(a_t, dtype=torch.float32))
            obs, _, _, _, info = env.step(a)
            err_sum += float(info["point_err"].mean())
        x, y = torch.cat(xs), torch.cat(ys)
        if it < cfg.norm_iters and not resumed:
            ac.actor_norm.update(x)
        idx = (head + torch.arange(x.shape[0])) % cfg.buffer_size
        buf_x[idx], buf_y[idx] = x, y
        head = int(idx[-1]) + 1
        n_buf = min(cfg.buffer_size, n_buf + x.shape[0])
        with torch.no_grad():  # the student's error on the fresh batch, before this iteration's update
            fresh = float(((ac.mean_from_input(x) - y) ** 2).mean())
        loss_sum = 0.0
        for _ in range(cfg.grad_steps):
            b = torch.randint(0, n_buf, (cfg.batch_size,))
            loss = ((ac.mean_from_input(buf_x[b]) - buf_y[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(ac.actor_parameters(), 1.0)
            opt.step()
            loss_sum += float(loss.detach())
        it += 1
        env_steps += T * E
        row = {"iteration": it, "env_steps": env_steps, "loss": loss_sum / cfg.grad_steps, "fresh_mse": fresh,
               "point_err_m": err_sum / T, "beta": beta, "d_max_m": env.forces.max_displacement,
               "wall_s": round(time.time() - t0, 1)}
        if cfg.probe_every and it % cfg.probe_every == 0:
            row.update(probe_slope(ac))
        curve.append(row)
        if it % cfg.save_every == 0:
            save()
        if bar is not None:
            now = time.time()
            bar.set_description(f"distill {cfg.env.mode} it {it} mse {fresh:.3f} err {100 * err_sum / T:.1f} cm",
                                refresh=False)
            bar.update(int(now - last_t))
            last_t += int(now - last_t)
    save()
    if bar is not None:
        bar.close()
    return curve


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=MODES, default="chip", help="chip | falcon (c = 0, forces) | noperturb")
    ap.add_argument("--out", required=True, help="run directory (resumed when it holds ckpt.pt)")
    ap.add_argument("--minutes", type=float, default=20.0, help="wall-clock budget of this invocation")
    ap.add_argument("--iterations", type=int, default=100_000, help="cap on the total iterations")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain-mlp", action="store_true", help="no bilinear 1/k term in the actor")
    ap.add_argument("--teacher", choices=("reference", "ik"), default="reference",
                    help="the label's joint goal: IK from the current joints (ik) or the reference joints")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = DistillConfig(env=EnvConfig(num_envs=a.num_envs, mode=a.mode), iterations=a.iterations,
                        minutes=a.minutes, seed=a.seed, teacher=a.teacher, compliance_head=not a.plain_mlp)
    curve = distill(cfg, a.out, progress=not a.no_progress)
    print(json.dumps({"mode": a.mode, "final": curve[-1] if curve else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
