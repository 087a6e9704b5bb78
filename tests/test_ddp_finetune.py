"""Multi-process fine-tuning: ``torchrun --nproc_per_node 2`` on CPU (gloo, through accelerate).

* After 5 steps the parameters equal one process trained on the concatenated batch (the two ranks'
  batches of each step, in the same data order, dropout off) within 1e-5. The flow-matching noise of
  a rank is drawn from that rank's RNG stream (seed + 1 + rank); the reference draws each half's
  noise from the same stream, and its gradient is the mean of the two halves' gradients, which is the
  gradient of the concatenated batch's loss (a per-sample mean; no padded steps in this data).
* Checkpoints are written once: the model files and training state by rank 0 only (each rank keeps
  its own ``rng_rank<r>.pt``), the logs by rank 0.
* A 2-process run killed (SIGKILL) after step 3 resumes from its step-2 checkpoint and ends with
  the parameters of the uninterrupted run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

TESTS = Path(__file__).resolve().parent
STEPS, SAVE, KILL_AFTER, BATCH = 5, 2, 3, 4

SCRIPT = textwrap.dedent("""
    import json, os, signal, sys
    sys.path.insert(0, {tests!r})
    import torch
    torch.set_num_threads(1)
    from test_ddp_finetune import data, run_config
    from chip_vla.model import checkpoint as ck
    from chip_vla.train import training

    out, resume, kill_after = sys.argv[1], sys.argv[2] == "1", int(sys.argv[3])
    rank = int(os.environ["RANK"])
    saves = []
    real_save = ck.save_model_files

    def counted(directory, *a, **k):  # which rank wrote model files, for which checkpoint
        saves.append(os.path.basename(str(directory)))
        return real_save(directory, *a, **k)

    ck.save_model_files = counted

    def on_step(step, loss):
        if step == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    res = training.finetune(out, data(), run_config(), resume=resume, on_step=on_step, progress=False)
    with open(os.path.join(out, f"saves_rank{{rank}}.json"), "w") as f:
        json.dump({{"saves": saves, "step": res.step}}, f)
""")


def data():
    from test_model_helpers import known_data

    return known_data(n_train=24, n_val=4)


def run_config():
    from test_model_helpers import tiny_config, tiny_train

    from chip_vla.model.configuration_chip_vla import RunConfig

    return RunConfig(model=tiny_config(dropout=0.0, random_shift_px=0),
                     train=tiny_train(steps=STEPS, batch_size=BATCH, save_every=SAVE, val_every=100, log_every=1,
                                      torch_threads=1))


def _torchrun(script: Path, out: Path, resume: bool = False, kill_after: int = -1) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env.pop("ACCELERATE_MIXED_PRECISION", None)
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           str(script), str(out), "1" if resume else "0", str(kill_after)],
                          env=env, capture_output=True, text=True, timeout=600)


def _weights(run: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    from chip_vla.model import checkpoint as ck

    return load_file(str((run / ck.CHECKPOINTS / ck.LAST).resolve() / ck.WEIGHTS_NAME))


def _reference(halves: tuple[int, ...] = (0, 1)) -> dict[str, torch.Tensor]:
    """One process, 5 steps on the concatenated batches of ranks ``halves`` (each half with its rank's noise)."""
    from torch.utils.data import default_collate

    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
    from chip_vla.train.sampler import StreamBatchSampler
    from chip_vla.train.training import lr_lambda

    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rng0 = torch.get_rng_state()
    try:
        d, cfg = data(), run_config()
        tc = cfg.train
        torch.manual_seed(tc.seed)
        policy = ChipVLAPolicy.create(cfg.model, d.stats, d.instructions)
        params = [p for p in policy.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=tc.lr, betas=tc.betas, eps=tc.adam_eps, weight_decay=tc.weight_decay,
                                fused=True)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(tc.steps, tc.warmup_ratio))
        samplers = [StreamBatchSampler(len(d.train), tc.batch_size, tc.seed, 0, tc.steps, rank=r, world_size=2)
                    for r in (0, 1)]
        streams = []
        for r in (0, 1):
            torch.manual_seed(tc.seed + 1 + r)
            streams.append(torch.get_rng_state())
        policy.train()
        for step in range(tc.steps):
            # gradient of the mean loss over the concatenated batch = mean of the halves' gradients, summed in
            # the order DDP's all-reduce uses (each rank's gradient divided by the world size, then added)
            total = [torch.zeros_like(p) for p in params]
            for r in halves:
                batch = default_collate([d.train[i] for i in samplers[r].batch_for_step(step)])
                torch.set_rng_state(streams[r])
                opt.zero_grad(set_to_none=True)
                policy(batch)[0].backward()
                streams[r] = torch.get_rng_state()
                for t, p in zip(total, params, strict=True):
                    if p.grad is not None:
                        t.add_(p.grad / len(halves))
            for t, p in zip(total, params, strict=True):
                p.grad = t
            if tc.grad_clip_norm > 0:
                torch.nn.utils.clip_grad_norm_(params, tc.grad_clip_norm)
            opt.step()
            sched.step()
        return {k: v.detach().clone() for k, v in policy.model.state_dict().items()}
    finally:
        torch.set_rng_state(rng0)
        torch.set_num_threads(n_threads)


@pytest.fixture(scope="module")
def script(tmp_path_factory) -> Path:
    s = tmp_path_factory.mktemp("ddp") / "train_ddp.py"
    s.write_text(SCRIPT.format(tests=str(TESTS)))
    return s


@pytest.fixture(scope="module")
def ddp_run(script, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ddp_run") / "run"
    r = _torchrun(script, out)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_ddp_two_processes_equal_one_process_on_the_concatenated_batch(ddp_run):
    got, ref = _weights(ddp_run), _reference()
    assert set(got) <= set(ref) and len(got) > 10
    worst = max(float((got[k].float() - ref[k].float()).abs().max()) for k in got)
    print(f"DDP vs one process on the concatenated batch: largest parameter difference {worst:.3g}")
    assert worst <= 1e-5, f"largest parameter difference {worst:.3g}"
    # the comparison discriminates: without the gradient all-reduce rank 0 would end where its half alone leads
    alone = _reference(halves=(0,))
    assert max(float((got[k].float() - alone[k].float()).abs().max()) for k in got) > 100 * max(worst, 1e-7)
    moved = max(float((got[k].float() - _initial()[k].float()).abs().max()) for k in got)
    assert moved > 1e-4  # the 5 steps changed the parameters


def _initial() -> dict[str, torch.Tensor]:
    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy

    d, cfg = data(), run_config()
    rng0 = torch.get_rng_state()
    torch.manual_seed(cfg.train.seed)
    try:
        return dict(ChipVLAPolicy.create(cfg.model, d.stats, d.instructions).model.state_dict())
    finally:
        torch.set_rng_state(rng0)


def test_ddp_checkpoints_are_written_once_by_rank_0(ddp_run):
    from chip_vla.model import checkpoint as ck
    from chip_vla.train.run_logs import read_csv

    r0 = json.loads((ddp_run / "saves_rank0.json").read_text())
    r1 = json.loads((ddp_run / "saves_rank1.json").read_text())
    assert r0["saves"] == [".tmp-step_000002", ".tmp-step_000004", ".tmp-step_000005"] and r1["saves"] == []
    assert r0["step"] == r1["step"] == STEPS
    ckpts = ddp_run / ck.CHECKPOINTS
    assert sorted(p.name for p in ckpts.iterdir()) == ["last", "step_000002", "step_000004", "step_000005"]
    assert not list(ckpts.glob(".tmp-*"))
    last = (ckpts / ck.LAST).resolve()
    assert sorted(p.name for p in last.glob("rng_rank*.pt")) == ["rng_rank0.pt", "rng_rank1.pt"]
    assert [row["step"] for row in read_csv(ddp_run / "train_log.csv")] == list(range(1, STEPS + 1))  # one writer


def test_ddp_resume_after_kill_ends_with_the_uninterrupted_parameters(script, ddp_run, tmp_path):
    from chip_vla.model import checkpoint as ck

    out = tmp_path / "run"
    killed = _torchrun(script, out, kill_after=KILL_AFTER)
    assert killed.returncode != 0
    assert (out / ck.CHECKPOINTS / ck.LAST).resolve().name == "step_000002"
    assert not (out / "saves_rank0.json").exists()
    resumed = _torchrun(script, out, resume=True)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads((out / "saves_rank0.json").read_text())["saves"] == [".tmp-step_000004", ".tmp-step_000005"]
    got, ref = _weights(out), _weights(ddp_run)
    assert set(got) == set(ref)
    worst = max(float((got[k].float() - ref[k].float()).abs().max()) for k in got)
    assert worst <= 1e-6, f"resumed run differs from the uninterrupted one by {worst:.3g}"
