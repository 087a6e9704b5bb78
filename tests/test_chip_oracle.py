"""The analytic Hooke oracle (the bench's ceiling, the distillation teacher) and the distillation loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from chip_vla.chip.env import ChipEnv, EnvConfig
from chip_vla.chip.evaluate import HELD_OUT_SEED, UpperBodySim, control_input
from chip_vla.chip.oracle import HookeOracle, teacher_actions
from chip_vla.chip.reference import ReferenceConfig, build_library


def push(oracle: HookeOracle, sim: UpperBodySim, pose, c: float, f_root: np.ndarray) -> float:
    """Steady displacement of the right wrist along a constant push (root frame) from pose (q, pos, rot)."""
    q0, pos, rot = pose
    cmd = control_input(pos, rot, np.array([0.0, c]))
    oracle.reset(sim.reset(q0))
    for _ in range(25):
        sim.apply(oracle.step(cmd, sim.proprio()))
        sim.step()
    x0 = sim.three_point()[0][2].copy()
    sim.forces[1] = sim.d.xmat[sim.ub.root_body].reshape(3, 3) @ f_root
    for _ in range(75):
        sim.apply(oracle.step(cmd, sim.proprio()))
        sim.step()
    sim.forces[:] = 0.0
    u = f_root / np.linalg.norm(f_root)
    return float((sim.three_point()[0][2] - x0) @ u)


def test_hooke_oracle_yields_by_hookes_law_through_the_pd():
    sim = UpperBodySim()
    lib = build_library(sim.ub, ReferenceConfig(num_clips=1, clip_s=0.5, seed=HELD_OUT_SEED + 1))
    pose = (lib.q[0, 0], lib.pos[0, 0], lib.rot[0, 0])
    oracle = HookeOracle(sim.ub, lambda: sim.forces)
    assert push(oracle, sim, pose, 0.02, np.array([-5.0, 0.0, 0.0])) == pytest.approx(0.10, rel=0.05)
    assert push(oracle, sim, pose, 0.01, np.array([0.0, -10.0, 0.0])) == pytest.approx(0.10, rel=0.05)
    assert abs(push(oracle, sim, pose, 0.0, np.array([10.0, 0.0, 0.0]))) < 0.003  # stiff: the feed-forward resists


def test_teacher_holds_the_reference_under_force_and_the_feedforward_matters():
    """Teacher actions (privileged force) keep the wrists on the reference; without the force term they yield."""
    cfg = EnvConfig(num_envs=6, mode="falcon", episode_s=2.0, reference=ReferenceConfig(num_clips=4, clip_s=2.0))
    errs = {}
    for use_force in (True, False):
        env = ChipEnv(cfg)
        e = []
        for _ in range(80):
            q_ref, dq_ref, _, _ = env.reference_frame(1)
            f = env.force_next if use_force else np.zeros_like(env.force_next)
            _, _, _, _, info = env.step(teacher_actions(env.ub, env.data, q_ref, dq_ref, f))
            active = np.linalg.norm(env.force_next, axis=-1) > 5.0  # (E, 2) hands pushed hard next
            e.extend(info["point_err"][:, 1:][active].tolist())
        errs[use_force] = float(np.mean(e))
    assert errs[True] < 0.02 and errs[False] > 2 * errs[True]


def test_distill_runs_resumes_and_exports(tmp_path):
    from chip_vla.chip.distill import DistillConfig, distill
    from chip_vla.chip.export import export_onnx
    from chip_vla.chip.train import policy_from_checkpoint

    torch.manual_seed(0)
    env = EnvConfig(num_envs=4, episode_s=2.0, reference=ReferenceConfig(num_clips=4, clip_s=2.0))
    cfg = DistillConfig(env=env, hidden=(32,), steps_per_env=8, buffer_size=256, batch_size=32, grad_steps=20,
                        lr=3e-3, beta_iters=2, probe_every=0, iterations=3, save_every=1)
    curve = distill(cfg, tmp_path, progress=False)
    assert [r["iteration"] for r in curve] == [1, 2, 3] and curve[0]["beta"] == 1.0
    assert curve[-1]["loss"] < curve[0]["loss"]  # the student fits the teacher's labels
    more = distill(dataclasses.replace(cfg, iterations=4), tmp_path, progress=False)  # resumes
    assert [r["iteration"] for r in more] == [1, 2, 3, 4] and more[-1]["beta"] == 0.0
    ac, conf = policy_from_checkpoint(tmp_path / "ckpt.pt")  # weights_only=True load
    assert conf["ppo"]["hidden"] == [32] and ac.compliance_head is not None  # the bilinear 1/k term
    import onnxruntime as ort

    from chip_vla.chip.export import DeployPolicy

    obs = torch.randn(5, 957)
    obs[:, 21:23] = torch.rand(5, 2) * 0.5  # 10 x 1/k
    sess = ort.InferenceSession(str(export_onnx(ac, tmp_path / "p.onnx")), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        want = DeployPolicy(ac)(obs).numpy()
        no_c = obs.clone()
        no_c[:, 21:23] = 0.0
        assert not np.allclose(DeployPolicy(ac)(no_c).numpy(), want)  # 1/k reaches the actions
    np.testing.assert_allclose(sess.run(None, {"obs": obs.numpy()})[0], want, atol=1e-5)
