"""The pipeline end to end at tiny scale (collect -> finetune -> eval through the CLI) and the rollout runner.

The runner's checks (hold on failure, compliance override, determinism, layout errors, policy
server) use the tiny checkpoint fine-tuned here on two short expert episodes; success is not
asserted (a 4-step model on 2 demos is not meant to solve anything).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil

import numpy as np
import pytest

from chip_vla import cli, layout
from chip_vla.model.checkpoint import resolve_checkpoint
from chip_vla.runtime.rollout import PolicyRunner, RolloutError, RunnerConfig, check_schema, make_runner
from chip_vla.tasks import load_task
from chip_vla.tasks.env import TaskEnv
from chip_vla.tasks.evaluate import TrialConfig, run_trial
from chip_vla.tasks.policy import PolicySpec

TASK = "box_lift"
SHORT_S = 1.5  # simulated seconds per test trial


# ----------------------------------------------------------------------------- collect
def test_collected_dataset_opens_in_lerobot_with_the_expert_episodes(pipeline):
    from lerobot.datasets import LeRobotDataset

    from chip_vla import constants as C
    from chip_vla.data.meta import load_chip_meta
    from chip_vla.data.reader import open_dataset

    ds = LeRobotDataset("chip_vla/local", root=pipeline["ds"], video_backend="pyav")
    reader = open_dataset(pipeline["ds"])
    meta = load_chip_meta(pipeline["ds"])
    assert ds.num_episodes == 2 and ds.fps == 20
    assert [e.seed for e in meta.episodes] == [0, 1]
    instr = load_task(TASK).instruction
    for rec, ep in zip(meta.episodes, reader.episodes, strict=True):
        assert rec.task_id == TASK and rec.instruction == instr
        assert rec.length == 20  # 1.0 s at 20 Hz: one (observation, action) frame per step
        phases = rec.info["phases"]
        assert phases[0][0] == 0 and all(isinstance(p, str) for _, p in phases)  # the expert's phase timeline
        cols = reader.read_columns(ep, [C.ACTION, C.OBS_STATE, C.CONTACT_FORCE])
        item = ds[ep.length - 1 if ep.index == 0 else 20 + 5]
        t = int(item["frame_index"])
        np.testing.assert_array_equal(item[C.ACTION].numpy(), cols[C.ACTION][t].astype(np.float32))
        # the expert's compliance for this box is the operator's rule (mass-dependent, in [0.002, 0.02])
        comp = cols[C.ACTION][:, layout.ACTION_COMPLIANCE]
        assert np.all((comp >= 0.002 - 1e-6) & (comp <= 0.02 + 1e-6))
    # the operator starts to squat: the base height command goes down; the joints move with it
    assert cols[C.ACTION][-1, layout.ACTION["base.height"]] < cols[C.ACTION][0, layout.ACTION["base.height"]] - 1e-3
    assert np.ptp(cols[C.OBS_STATE][:, layout.STATE_JOINTS], axis=0).max() > 1e-3


def test_collect_refuses_an_existing_dataset_and_resumes_it(pipeline, tmp_path, capsys):
    from chip_vla.data.meta import load_chip_meta

    ds = tmp_path / "ds"
    shutil.copytree(pipeline["ds"], ds)
    assert cli.main(["collect", "--task", TASK, "--episodes", "3", "--out", str(ds), "--image-size", "32", "32",
                     "--no-progress"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["collect", "--task", TASK, "--episodes", "3", "--out", str(ds), "--time-limit", "0.5",
                     "--keep-failures", "--resume", "--image-size", "32", "32", "--no-progress"]) == 0
    meta = load_chip_meta(ds)
    assert [e.seed for e in meta.episodes] == [0, 1, 2]  # the seed sequence continues


# ----------------------------------------------------------------------------- end to end
def test_end_to_end_collect_finetune_eval(pipeline, tmp_path, capsys):
    out = tmp_path / "eval"
    assert cli.main(["eval", "--checkpoint", str(pipeline["run"]), "--task", TASK, "--trials", "2", "--seed", "1000",
                     "--time-limit", str(SHORT_S), "--out", str(out), "--no-progress"]) == 0
    assert "% success" in capsys.readouterr().out
    info = json.loads((out / "eval_info.json").read_text())
    # the CLI's CPU default runs the checkpoint's cached, parity-checked ONNX export
    ckpt = resolve_checkpoint(pipeline["run"])
    assert info["task"] == TASK and info["policy"] == f"checkpoint:{ckpt / 'policy.onnx'}"
    eps = info["per_episode"]
    assert [e["seed"] for e in eps] == [1000, 1001] and info["aggregated"]["n_episodes"] == 2
    for e in eps:
        assert 0 < e["time_s"] <= SHORT_S + 1e-6
        assert e["success"] is False or e["failure_mode"] is None
        # queried every 8 policy steps (0.4 s) until the episode ended; nothing rejected
        n_steps = math.ceil(e["time_s"] * 20 - 1e-6)  # an episode that ends mid-step (fell at 0.82 s) ran that step
        assert e["policy"]["queries"] == -(-n_steps // 8) and e["policy"]["n_errors"] == 0, e["policy"]
        assert e["policy_latency_ms"]["n"] == e["policy"]["queries"]
    assert info["assists"]["base_assist"] == load_task(TASK).base_assist
    assert (out / "eval_summary.png").stat().st_size > 0


def test_onnx_runtime_is_exported_once_and_acts_as_the_torch_checkpoint(pipeline, tmp_path):
    from chip_vla.model.onnx_policy import cached_onnx, sidecar_path

    run = tmp_path / "run"
    shutil.copytree(pipeline["run"], run, symlinks=True)
    ckpt = resolve_checkpoint(run)
    (ckpt / "policy.onnx").unlink(missing_ok=True)
    spec = PolicySpec(kind="checkpoint", checkpoint=str(run), runtime="onnx").resolved()
    onnx = ckpt / "policy.onnx"
    assert spec.checkpoint == str(onnx) and spec.name == f"checkpoint:{onnx}"
    assert json.loads(sidecar_path(onnx).read_text())["parity_max_abs_diff"] < 1e-3
    first = onnx.stat().st_mtime_ns
    assert cached_onnx(run) == onnx and onnx.stat().st_mtime_ns == first  # reused
    w = ckpt / "model.safetensors"
    os.utime(w, ns=(first + 10**9, first + 10**9))  # a newer mtime alone (a fresh clone) -> reused
    cached_onnx(run)
    assert onnx.stat().st_mtime_ns == first
    from safetensors.torch import load_file, save_file

    state = load_file(str(w))
    k = next(k for k, v in state.items() if v.is_floating_point())
    state[k] = state[k] + 0.01  # other weights (their SHA-256 changes) -> exported again
    save_file(state, str(w))
    cached_onnx(run)
    assert onnx.stat().st_mtime_ns > first
    # the same observation and noise give the same chunk through both runtimes
    chunks = []
    for p in (str(run), spec.checkpoint):
        runner = make_runner(checkpoint=p)
        env = TaskEnv(load_task(TASK))
        obs = env.reset(1000)
        runner.reset(env, 1000)
        runner.select_action(obs)
        chunks.append(runner.executor.latest_chunk.copy())
        env.close()
    assert np.abs(chunks[0] - chunks[1]).max() < 1e-3


def test_rollout_cli_writes_video_and_rrd(pipeline, tmp_path, capsys):
    out = tmp_path / "one"
    assert cli.main(["rollout", "--checkpoint", str(pipeline["run"]), "--task", TASK, "--seed", "1000",
                     "--time-limit", "0.5", "--video", "--rrd", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "queries" in text and "wrote" in text
    assert (out / "videos" / "episode_000_seed_1000.mp4").stat().st_size > 0
    assert (out / "rrd" / "episode_000_seed_1000.rrd").stat().st_size > 0


def test_same_checkpoint_and_seed_give_the_same_episode(pipeline):
    spec = PolicySpec(kind="checkpoint", checkpoint=str(pipeline["run"]))
    task = load_task(TASK)
    a, b = (run_trial(TrialConfig(task=task, policy=spec, seed=1003, episode_ix=0, time_limit_s=SHORT_S))
            for _ in range(2))
    assert a.comparable() == b.comparable()
    c = run_trial(TrialConfig(task=task, policy=spec, seed=1004, episode_ix=0, time_limit_s=SHORT_S))
    assert c.layout != a.layout  # another seed is another scene (the comparison above is not vacuous)


# ----------------------------------------------------------------------------- runner behaviour
class FlakySource:
    """Wraps a policy: call 1 is the runner's warm-up; the 2nd real query raises, the 3rd returns NaN."""

    def __init__(self, policy) -> None:
        self.policy, self.n = policy, 0
        self.config = policy.config
        self.outputs: dict[int, np.ndarray] = {}

    def predict_action_chunk(self, obs, noise=None):
        self.n += 1
        if self.n == 3:
            raise ConnectionError("server went away")
        out = np.asarray(self.policy.predict_action_chunk(obs, noise=noise), np.float64)
        if self.n == 4:
            out[..., 4] = np.nan
        self.outputs[self.n] = out[0].copy()
        return out


def _drive(runner: PolicyRunner, task_id: str, seed: int, steps: int) -> tuple[TaskEnv, list[np.ndarray]]:
    env = TaskEnv(load_task(task_id))
    obs = env.reset(seed)
    runner.reset(env, seed)
    actions = []
    for _ in range(steps):
        a = runner.select_action(obs)
        actions.append(a)
        res = env.step(a)
        assert not (res.done and res.failure_mode in ("nan", "bad_action")), res.reason
        obs = res.obs
    env.close()
    return env, actions


def test_failed_and_invalid_predictions_hold_the_last_plan(pipeline):
    from chip_vla.model.onnx_policy import load_any_policy
    from chip_vla.runtime.serving.policy_protocol import Schema

    policy = load_any_policy(pipeline["run"])
    source = FlakySource(policy)
    runner = PolicyRunner(source, Schema.from_policy(policy), "flaky", RunnerConfig(n_action_steps=4))
    _, actions = _drive(runner, TASK, 1000, 16)  # queries at steps 0, 4 (raises), 8 (NaN), 12
    assert runner.queries == 4 and runner.executor.rejected == 2 and len(runner.errors) == 2
    assert "ConnectionError" in runner.errors[0] and "NaN" in runner.errors[1]
    # steps 0..11 execute the first chunk (no other valid plan came), step 12 the fresh one
    for k in range(12):
        np.testing.assert_allclose(actions[k], source.outputs[2][k], atol=1e-6)
    np.testing.assert_allclose(actions[12], source.outputs[5][0], atol=1e-6)
    assert all(np.all(np.isfinite(a)) for a in actions)


def test_compliance_override_replaces_the_policy_output(pipeline):
    runner = make_runner(checkpoint=str(pipeline["run"]), config=RunnerConfig(compliance_override=(0.0, 0.05)))
    _, actions = _drive(runner, TASK, 1001, 3)
    for a in actions:
        np.testing.assert_array_equal(a[layout.ACTION_COMPLIANCE], [0.0, 0.05])


def test_layout_and_task_errors_come_before_the_first_step(pipeline, tmp_path, capsys):
    from chip_vla.runtime.serving.policy_protocol import Schema

    instr = load_task(TASK).instruction
    with pytest.raises(RolloutError, match="40-float state"):
        check_schema(Schema(state_dim=40, instructions=(instr,)), instr, TASK, "ckpt")
    with pytest.raises(RolloutError, match="wrist"):
        check_schema(Schema(cameras=("left", "wrist"), instructions=(instr,)), instr, TASK, "ckpt")
    check_schema(Schema(instructions=(instr,)), instr, TASK, "ckpt")  # the matching one passes
    # the tiny checkpoint knows box_lift only: another task is refused before any trial runs
    out = tmp_path / "other"
    assert cli.main(["eval", "--checkpoint", str(pipeline["run"]), "--task", "hold_and_wipe", "--trials", "1",
                     "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "hold_and_wipe" in err and "--allow-unseen-task" in err and not out.exists()
    assert cli.main(["rollout", "--checkpoint", str(tmp_path / "nope"), "--task", TASK, "--out", str(out),
                     "--no-progress"]) == 2
    assert "nope" in capsys.readouterr().err


def test_policy_server_gives_the_in_process_actions_and_a_dead_server_is_held(pipeline):
    from chip_vla.model.onnx_policy import load_any_policy
    from chip_vla.runtime.serving.policy_server import PolicyServer

    server = PolicyServer(load_any_policy(pipeline["run"]), "tcp://127.0.0.1:*").start()
    try:
        remote = make_runner(server=server.endpoint, timeout_s=2.0)
        _, a_remote = _drive(remote, TASK, 1002, 9)
        local = make_runner(checkpoint=str(pipeline["run"]))
        _, a_local = _drive(local, TASK, 1002, 9)
        # the first chunk from the same observation and noise (later ones see states that differ by float noise)
        np.testing.assert_allclose(np.array(a_remote[:8]), np.array(a_local[:8]), atol=1e-5)
        assert remote.queries == local.queries == 2
        remote = make_runner(server=server.endpoint, timeout_s=0.3)
        env = TaskEnv(load_task(TASK))
        obs = env.reset(1002)
        remote.reset(env, 1002)
        for i in range(17):  # queries at 0, 8, 16: the server dies after the first
            if i == 1:
                server.stop()
            res = env.step(remote.select_action(obs))
            obs = res.obs
        env.close()
        assert remote.queries == 3 and len(remote.errors) == 2 and "PolicyTimeoutError" in remote.errors[0]
    finally:
        server.stop()


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    yield
    torch.set_num_threads(n)
    os.environ.pop("CHIP_VLA_EVAL_WORKERS", None)


def test_pipeline_demo_runs_every_stage_and_continues(tmp_path):
    from conftest import TINY_MODEL

    from chip_vla.app.pipeline import PipelineConfig, run_pipeline

    model = {k: (tuple(v) if isinstance(v, list) else v) for k, v in TINY_MODEL.items() if k != "image_size"}
    cfg = PipelineConfig(task=TASK, demos=2, image_size=32, train_steps=2, batch_size=4, model_overrides=model,
                         eval_trials=1, time_limit_s=0.5, workers=1, video=False, progress=False, keep_failures=True)
    r = run_pipeline(cfg, tmp_path)
    assert r["collect"]["episodes"] == 2 and r["finetune"]["steps"] == 2 and r["eval"]["n_episodes"] == 1
    assert r["compliance"]["phases"] and r["compliance"]["overall_mae"] is not None
    text = (tmp_path / "report.md").read_text()
    assert "What this scale means" in text and "| phase |" in text
    assert json.loads((tmp_path / "report.json").read_text())["task"] == TASK
    stamp = (tmp_path / "eval" / "eval_info.json").stat().st_mtime_ns
    done = run_pipeline(cfg, tmp_path)  # finished: nothing runs again
    assert done["eval"] == json.loads(json.dumps(r["eval"]))
    assert (tmp_path / "eval" / "eval_info.json").stat().st_mtime_ns == stamp
    more = dataclasses.replace(cfg, eval_trials=2, committed_checkpoint=str(tmp_path / "run"))
    again = run_pipeline(more, tmp_path)  # another evaluation skips the finished stages
    assert again["collect"]["skipped"] and again["finetune"]["skipped"] and again["eval"]["n_episodes"] == 2
    # a trained policy beside it on the same trials (here the same run: the same verdicts)
    c = again["committed"]
    assert c["n_episodes"] == 2 and c["failure_modes"] == again["eval"]["failure_modes"]
    assert "the committed policy" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "eval_committed" / "eval_info.json").exists()
