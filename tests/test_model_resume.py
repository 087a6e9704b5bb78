"""Resume after ``kill -9``: the loss curve continues exactly; the sampler order is a function of (seed, step)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from chip_vla.train.run_logs import read_csv
from chip_vla.train.sampler import StreamBatchSampler

TESTS = Path(__file__).resolve().parent
STEPS, SAVE, KILL_AT = 12, 4, 7

SCRIPT = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {tests!r})
    import torch
    torch.set_num_threads(1)
    from test_model_helpers import known_data, tiny_config, tiny_train
    from chip_vla.model.configuration_chip_vla import RunConfig
    from chip_vla.train.training import finetune

    out, resume, kill_at = sys.argv[1], sys.argv[2] == "1", int(sys.argv[3])
    # dropout and random shift on: resume must restore the RNG, not only weights and data order
    run = RunConfig(model=tiny_config(dropout=0.1, random_shift_px=2),
                    train=tiny_train(steps={steps}, save_every={save}, log_every=1, val_every={save}, batch_size=8))

    def on_step(step, loss):
        if step == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    finetune(out, known_data(n_train=40, n_val=8, pad_last=3), run, resume=resume, on_step=on_step,
             progress=False)
""")


def _run(script: Path, out: Path, resume: bool, kill_at: int = -1) -> int:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(script), str(out), "1" if resume else "0", str(kill_at)],
                          env=env, capture_output=True, timeout=300).returncode


def test_resume_after_sigkill_continues_the_same_loss_curve(tmp_path):
    script = tmp_path / "train.py"
    script.write_text(SCRIPT.format(tests=str(TESTS), steps=STEPS, save=SAVE))
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert _run(script, ref, resume=False) == 0

    assert _run(script, cut, resume=False, kill_at=KILL_AT) == -signal.SIGKILL
    last = (cut / "checkpoints" / "last").resolve()
    assert last.name == "step_000004"  # the checkpoint before the kill
    assert [r["step"] for r in read_csv(cut / "train_log.csv")] == list(range(1, KILL_AT + 1))
    assert not list((cut / "checkpoints").glob(".tmp-*"))

    assert _run(script, cut, resume=True) == 0
    ref_rows, cut_rows = read_csv(ref / "train_log.csv"), read_csv(cut / "train_log.csv")
    assert [r["step"] for r in cut_rows] == list(range(1, STEPS + 1))  # rows 5..7 of the killed run replaced
    np.testing.assert_allclose([r["loss"] for r in cut_rows], [r["loss"] for r in ref_rows], rtol=1e-6)
    np.testing.assert_allclose([r["lr"] for r in cut_rows], [r["lr"] for r in ref_rows], rtol=1e-9)
    ref_val, cut_val = read_csv(ref / "val_log.csv"), read_csv(cut / "val_log.csv")
    assert [r["step"] for r in cut_val] == [4, 8, 12]
    np.testing.assert_allclose([r["val_loss"] for r in cut_val], [r["val_loss"] for r in ref_val], rtol=1e-6)
    assert sorted(p.name for p in (cut / "checkpoints").iterdir()) == ["last", "step_000004", "step_000008",
                                                                       "step_000012"]


def test_sampler_resumes_and_shards_the_same_stream():
    full = list(StreamBatchSampler(n=10, batch_size=4, seed=3, start_step=0, end_step=9))
    resumed = list(StreamBatchSampler(n=10, batch_size=4, seed=3, start_step=5, end_step=9))
    assert resumed == full[5:]
    flat = [i for b in full for i in b]
    for e in range(3):  # every epoch is a permutation
        assert sorted(flat[10 * e:10 * e + 10]) == list(range(10))
    assert flat[:10] != list(range(10))  # shuffled
    # two processes with batch 2 see together exactly the single-process batches of 4
    r0 = list(StreamBatchSampler(10, 2, 3, 0, 9, rank=0, world_size=2))
    r1 = list(StreamBatchSampler(10, 2, 3, 0, 9, rank=1, world_size=2))
    assert [a + b for a, b in zip(r0, r1, strict=True)] == full
    assert list(StreamBatchSampler(10, 4, 4, 0, 9)) != full  # the seed matters
