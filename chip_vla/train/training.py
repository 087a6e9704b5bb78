"""Fine-tuning loop of the chip_vla policy (library behind ``chip-vla finetune``).

* AdamW(0.95, 0.999), lr 1e-4, weight decay 1e-5, 5 % linear warm-up then cosine (GR00T defaults).
* Devices through ``accelerate``: one process on CPU or GPU, or several GPUs with
  ``accelerate launch -m chip_vla.app.cli finetune ...`` (``batch_size`` is per process).
* Checkpoints every ``save_every`` steps and at the end (see :mod:`chip_vla.model.checkpoint`),
  with optimizer, scheduler and RNG state; the data order is a function of (seed, step)
  (:mod:`chip_vla.train.sampler`), so ``resume`` after ``kill -9`` continues the same run.
* Validation on held-out episodes: the flow-matching loss and the MSE of the sampled chunk
  (normalised units), both with a fixed noise seed that does not touch the training RNG.
* Logs: ``train_log.csv``, ``val_log.csv``, TensorBoard in ``tb/``, a tqdm bar.
"""

from __future__ import annotations

import dataclasses
import math
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from chip_vla import constants as C
from chip_vla import provenance
from chip_vla.model import checkpoint as ck
from chip_vla.model.configuration_chip_vla import RunConfig
from chip_vla.model.errors import CheckpointError, ConfigError, OutputExistsError
from chip_vla.model.flow_matching import masked_mse
from chip_vla.model.modeling_chip_vla import ChipVLAPolicy, state_input
from chip_vla.train.data_bridge import TrainingData
from chip_vla.train.run_logs import RunLogger
from chip_vla.train.sampler import StreamBatchSampler

VAL_SEED = 20240917


@dataclass(frozen=True)
class TrainResult:
    """Summary of a finished (or already complete) run."""

    run_dir: Path
    checkpoint: Path  # checkpoints/last resolved
    step: int
    train_loss: float | None  # mean over the last log window
    val_loss: float | None
    val_action_mse: float | None
    samples_per_s: float | None
    data_wait_frac: float | None


def lr_lambda(steps: int, warmup_ratio: float) -> Callable[[int], float]:
    """Multiplier of the peak lr at scheduler step s: linear warm-up, then cosine to 0."""
    warm = max(1, math.ceil(warmup_ratio * steps)) if warmup_ratio > 0 else 0

    def f(s: int) -> float:
        if s < warm:
            return (s + 1) / warm
        progress = (s - warm) / max(1, steps - warm)
        return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))

    return f


def _rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                      "has_gauss": int(np_state[3]), "gauss": float(np_state[4])},
            "python": random.getstate()}


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    random.setstate(state["python"])


def _check_resume_config(saved: RunConfig, given: RunConfig, source: Path) -> RunConfig:
    """The saved run config, with ``steps`` and the machine's ``torch_threads`` / ``device`` taken from ``given``."""
    for name in ("batch_size", "seed", "val_fraction"):
        if getattr(saved.train, name) != getattr(given.train, name):
            raise ConfigError(f"{source}: train.{name}={getattr(saved.train, name)} in the run, "
                              f"{getattr(given.train, name)} requested; --resume needs the same value")
    skip = {"text_encoder", "text_feature_dim", "instructions", "stored_image_size"}
    for f in dataclasses.fields(saved.model):
        if f.name not in skip and getattr(saved.model, f.name) != getattr(given.model, f.name):
            raise ConfigError(f"{source}: model.{f.name}={getattr(saved.model, f.name)!r} in the run, "
                              f"{getattr(given.model, f.name)!r} requested; --resume needs the same model")
    return RunConfig(model=saved.model, train=dataclasses.replace(saved.train, steps=given.train.steps,
                                                                  torch_threads=given.train.torch_threads,
                                                                  device=given.train.device))


def _accelerator(device: str, mixed_precision: str):
    from accelerate import Accelerator

    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda' but no CUDA device is visible; use --device cpu or auto")
    cpu = device == "cpu" or not torch.cuda.is_available()
    return Accelerator(cpu=cpu, mixed_precision="no" if cpu else mixed_precision)


def _loader(ds, batch_sampler, num_workers: int, seed: int, pin: bool) -> DataLoader:
    # own generator: creating worker seeds must not consume the training RNG (resume determinism)
    return DataLoader(ds, batch_sampler=batch_sampler, num_workers=num_workers, pin_memory=pin,
                      generator=torch.Generator().manual_seed(seed), persistent_workers=False,
                      prefetch_factor=4 if num_workers > 0 else None)


@torch.no_grad()
def evaluate(policy: ChipVLAPolicy, loader: DataLoader, max_batches: int) -> tuple[float, float]:
    """(flow-matching loss, sampled-chunk MSE in normalised units) on ``loader``, fixed noise seed."""
    was = policy.training
    policy.eval()
    g = torch.Generator().manual_seed(VAL_SEED)
    losses, mses, weights = [], [], []
    dev = policy.device
    for i, batch in enumerate(loader):
        if max_batches and i >= max_batches:
            break
        loss, _ = policy(batch, generator=g)
        m, pp = policy.model, policy.processor
        images = batch.get(C.BATCH_IMAGE_FEATURES, batch.get(C.BATCH_IMAGES)).to(dev)
        hist = batch.get(C.BATCH_STATE_HISTORY) if policy.config.state_history else None
        state = batch[C.BATCH_STATE].to(dev)
        state_n = state_input(pp, state, None if hist is None else hist.to(dev))
        action_n = pp.normalize_action(batch[C.BATCH_ACTION].to(dev), state)
        emb = torch.as_tensor(batch.get(C.BATCH_EMBODIMENT, torch.zeros(len(images), dtype=torch.long))).to(dev)
        noise = torch.randn(action_n.shape, generator=g).to(dev)
        pred = m.sample_actions(images, m.language(list(batch[C.BATCH_INSTRUCTION])), state_n, emb, noise)
        pad = batch.get(C.BATCH_ACTION_PAD)
        mses.append(float(masked_mse(pred, action_n, pad.to(dev) if pad is not None else None)))
        losses.append(float(loss))
        weights.append(len(images))
    policy.train(was)
    w = np.asarray(weights, dtype=np.float64)
    return float(np.dot(losses, w) / w.sum()), float(np.dot(mses, w) / w.sum())


def finetune(out: str | Path, data: TrainingData, run_cfg: RunConfig, resume: bool = False,
             on_step: Callable[[int, float], None] | None = None, progress: bool = True) -> TrainResult:
    """Train (or continue) the run in ``out`` on ``data``; see the module docstring."""
    out = Path(out)
    saved_cfg_path = out / ck.CONFIG_NAME
    start_ckpt: Path | None = None
    if saved_cfg_path.exists():
        if not resume:
            raise OutputExistsError(f"{out} already holds a run ({saved_cfg_path.name}); pass --resume to continue "
                                    "it or choose another --out (nothing was overwritten)")
        saved = RunConfig.from_dict(ck.read_json(saved_cfg_path), str(saved_cfg_path))
        run_cfg = _check_resume_config(saved, run_cfg, saved_cfg_path)
        if (out / ck.CHECKPOINTS / ck.LAST).exists():
            start_ckpt = (out / ck.CHECKPOINTS / ck.LAST).resolve()
    tc = run_cfg.train
    acc = _accelerator(tc.device, tc.mixed_precision)
    if tc.torch_threads:
        torch.set_num_threads(tc.torch_threads)
    main = acc.is_main_process

    torch.manual_seed(tc.seed)
    if start_ckpt is not None:
        ck_run = ck.load_run_config(start_ckpt)
        policy = ChipVLAPolicy(ck_run.model, ck.NormStats.load(start_ckpt / ck.STATS_NAME))
        ck.load_state_dict_checked(start_ckpt / ck.WEIGHTS_NAME, policy.model)
        train_state = ck.load_training_state(start_ckpt)
        rng_path = start_ckpt / f"rng_rank{acc.process_index}.pt"
        if not rng_path.exists():
            raise CheckpointError(f"{rng_path}: file is missing (was the run started with another process count?)")
        rng = torch.load(rng_path, map_location="cpu", weights_only=True)
    elif saved_cfg_path.exists():  # config written, killed before the first checkpoint
        policy = ChipVLAPolicy(run_cfg.model, ck.NormStats.load(out / ck.STATS_NAME))
        policy.model.language.fill_from_encoder()
        train_state, rng = None, None
    else:
        model_cfg = run_cfg.model
        if model_cfg.stored_image_size is None and data.stored_image_size is not None:
            model_cfg = dataclasses.replace(model_cfg, stored_image_size=data.stored_image_size)
        policy = ChipVLAPolicy.create(model_cfg, data.stats, data.instructions)
        train_state, rng = None, None
    run_cfg = RunConfig(model=policy.config, train=tc)
    unknown = sorted(set(data.instructions) - set(policy.config.instructions))
    if unknown and policy.config.text_encoder == "learned":
        raise ConfigError(f"{out}: the data has instructions the run's learned table lacks: {unknown[:3]}")
    if main:  # what made this run: git state, pins, dataset fingerprints (chip_vla.provenance)
        ck.write_json(out / ck.PROVENANCE_NAME, provenance.record(datasets=data.roots,
                                                                  resumed=start_ckpt is not None))
    if main and not saved_cfg_path.exists():
        ck.write_json(saved_cfg_path, run_cfg.to_dict())
        ck.write_json(out / ck.STATS_NAME, policy.stats.to_dict())

    params = [p for p in policy.parameters() if p.requires_grad]
    # fused: one kernel for all parameters (CPU and CUDA); the per-tensor loop costs ~20 % of a small step
    opt = torch.optim.AdamW(params, lr=tc.lr, betas=tc.betas, eps=tc.adam_eps, weight_decay=tc.weight_decay,
                            fused=acc.device.type in ("cpu", "cuda"))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(tc.steps, tc.warmup_ratio))
    start = 0
    if train_state is not None:
        opt.load_state_dict(train_state["optimizer"])
        sched.load_state_dict(train_state["scheduler"])
        start = int(train_state["step"])
    model, opt = acc.prepare(policy, opt)
    policy = acc.unwrap_model(model)
    if rng is not None:
        _set_rng_state(rng)
    else:
        torch.manual_seed(tc.seed + 1 + acc.process_index)
        np.random.seed(tc.seed + acc.process_index)
        random.seed(tc.seed + acc.process_index)

    pin = acc.device.type == "cuda"
    sampler = StreamBatchSampler(len(data.train), tc.batch_size, tc.seed, start, tc.steps,
                                 rank=acc.process_index, world_size=acc.num_processes,
                                 tag_epochs=bool(getattr(data.train, "augment_copies", False)))
    train_loader = _loader(data.train, sampler, tc.num_workers, tc.seed, pin)
    val_loader = None
    if data.val is not None:
        val_loader = DataLoader(data.val, batch_size=tc.batch_size, shuffle=False, num_workers=tc.num_workers,
                                generator=torch.Generator().manual_seed(tc.seed))
    logger = RunLogger(out, start, enabled=main)

    def save(step: int) -> Path:
        return _save_checkpoint(acc, out, policy, opt, sched, run_cfg, step)

    def validate(step: int) -> tuple[float, float] | None:
        if val_loader is None or not main:
            return None
        vl, vm = evaluate(policy, val_loader, tc.val_batches)
        logger.val(step, vl, vm)
        return vl, vm

    from tqdm import tqdm

    bar = tqdm(total=tc.steps, initial=start, disable=not (main and progress), dynamic_ncols=True, desc="finetune")
    model.train()
    last_val: tuple[float, float] | None = None
    window: list[tuple[float, float, float]] = []  # (loss, step time, data wait)
    summary: tuple[float, float, float] | None = None
    it = iter(train_loader)
    step = start
    t_prev = time.perf_counter()
    while step < tc.steps:
        batch = next(it)
        t_data = time.perf_counter()
        with acc.autocast():
            loss, _ = model(batch)
        opt.zero_grad(set_to_none=True)
        acc.backward(loss)
        grad_norm = acc.clip_grad_norm_(params, tc.grad_clip_norm) if tc.grad_clip_norm > 0 else torch.tensor(0.0)
        opt.step()
        sched.step()
        step += 1
        loss_d = loss.detach()
        loss_v = float(acc.reduce(loss_d, reduction="mean") if acc.num_processes > 1 else loss_d)
        t_now = time.perf_counter()
        window.append((loss_v, t_now - t_prev, t_data - t_prev))
        t_prev = t_now
        if step % tc.log_every == 0 or step == tc.steps:
            summary = logger.train(step, window, sched.get_last_lr()[0], float(grad_norm),
                                   tc.batch_size * acc.num_processes)
            window = []
            bar.set_postfix(loss=f"{summary[0]:.4f}")
        if step % tc.val_every == 0 or step == tc.steps:
            last_val = validate(step) or last_val
        if step % tc.save_every == 0 or step == tc.steps:
            save(step)
        bar.update(1)
        if on_step is not None:
            on_step(step, loss_v)
        t_prev += time.perf_counter() - t_now  # exclude logging / validation / checkpoint time
    bar.close()
    logger.close()
    acc.wait_for_everyone()
    last = (out / ck.CHECKPOINTS / ck.LAST).resolve()
    return TrainResult(run_dir=out, checkpoint=last, step=step, train_loss=summary[0] if summary else None,
                       val_loss=last_val[0] if last_val else None, val_action_mse=last_val[1] if last_val else None,
                       samples_per_s=summary[1] if summary else None, data_wait_frac=summary[2] if summary else None)


def _save_checkpoint(acc, out: Path, policy: ChipVLAPolicy, opt, sched, run_cfg: RunConfig, step: int) -> Path:
    root = out / ck.CHECKPOINTS
    name = f"step_{step:06d}"
    tmp = root / f".tmp-{name}"
    if acc.is_main_process:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    acc.wait_for_everyone()
    torch.save(_rng_state(), tmp / f"rng_rank{acc.process_index}.pt")
    acc.wait_for_everyone()
    if acc.is_main_process:
        ck.save_model_files(tmp, policy, run_cfg)
        if (out / ck.PROVENANCE_NAME).is_file():
            shutil.copy2(out / ck.PROVENANCE_NAME, tmp / ck.PROVENANCE_NAME)
        ck.save_training_state(tmp, {"step": step, "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                                     "num_processes": acc.num_processes})
        ck.publish_dir(tmp, root / name)
        ck.point_last(root, name)
        keep = run_cfg.train.keep_last
        if keep:
            for old in sorted(root.glob("step_*"))[:-keep]:
                shutil.rmtree(old, ignore_errors=True)
    acc.wait_for_everyone()
    return root / name
