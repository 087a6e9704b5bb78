"""Checkpoints on disk: atomic writes, loading with one clear error per kind of damage.

A run directory::

    runs/NAME/config.json             RunConfig (model + train) of the run
    runs/NAME/normalization.json      NormStats of the training split
    runs/NAME/checkpoints/step_000500/{config.json, normalization.json, model.safetensors,
                                       training_state.pt, rng_rank0.pt}
    runs/NAME/checkpoints/last -> step_000500      (symlink, replaced atomically)

A checkpoint directory (``step_N`` or ``last``) is self-contained; :func:`load_policy` accepts
it or the run directory (then ``checkpoints/last``). Every directory is written under a
temporary name and renamed into place, so a ``kill -9`` leaves either the old or the new
checkpoint, never half of one.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from chip_vla.model.configuration_chip_vla import RunConfig
from chip_vla.model.errors import CheckpointError, ConfigError
from chip_vla.model.processor_chip_vla import NormStats

CONFIG_NAME = "config.json"
STATS_NAME = "normalization.json"
PROVENANCE_NAME = "provenance.json"  # chip_vla.provenance.record of the run (git, pins, dataset fingerprints)
WEIGHTS_NAME = "model.safetensors"
TRAIN_STATE_NAME = "training_state.pt"
CHECKPOINTS = "checkpoints"
LAST = "last"


# ----------------------------------------------------------------------------- atomic writes
def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"{path}: file is missing") from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: corrupt or truncated JSON ({e})") from None


def publish_dir(tmp_dir: Path, final_dir: Path) -> None:
    """Move a fully written ``tmp_dir`` to ``final_dir`` (replacing an older copy)."""
    if final_dir.exists():
        old = final_dir.with_name(f".old-{final_dir.name}-{os.getpid()}")
        os.replace(final_dir, old)
        os.replace(tmp_dir, final_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp_dir, final_dir)


def point_last(ckpt_root: Path, target_name: str) -> None:
    """Atomically make ``ckpt_root/last`` a relative symlink to ``target_name``."""
    tmp = ckpt_root / f".{LAST}-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(target_name, tmp)
    os.replace(tmp, ckpt_root / LAST)


# ----------------------------------------------------------------------------- save
def own_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The model's tensors without a frozen pretrained encoder's (those load from their wheel)."""
    prefix = model.images.frozen_prefix() if hasattr(model, "images") else None
    return {k: v for k, v in model.state_dict().items() if prefix is None or not k.startswith(prefix)}


def save_model_files(directory: Path, policy: Any, run_cfg: RunConfig, dtype: torch.dtype | None = None) -> None:
    """config.json + normalization.json + model.safetensors of ``policy`` into ``directory`` (``dtype``: cast,
    e.g. torch.float16 for a released checkpoint)."""
    from safetensors.torch import save_file

    directory.mkdir(parents=True, exist_ok=True)
    write_json(directory / CONFIG_NAME, run_cfg.to_dict())
    write_json(directory / STATS_NAME, policy.stats.to_dict())
    state = {k: v.detach().cpu().contiguous() for k, v in own_state_dict(policy.model).items()}
    if dtype is not None:
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    fd, tmp = tempfile.mkstemp(prefix=f".{WEIGHTS_NAME}.", dir=directory)
    os.close(fd)
    save_file(state, tmp, metadata={"format": "pt", "producer": "chip_vla"})
    os.replace(tmp, directory / WEIGHTS_NAME)


def save_pretrained(policy: Any, directory: str | Path, run_cfg: RunConfig | None = None,
                    dtype: torch.dtype | None = None) -> Path:
    """Write a self-contained checkpoint of ``policy`` to ``directory`` (atomically as a whole)."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{directory.name}-", dir=directory.parent))
    try:
        save_model_files(tmp, policy, run_cfg or RunConfig(model=policy.config), dtype)
        publish_dir(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def release_checkpoint(src: str | Path, out: str | Path, dataset_stats: str | Path | None = None) -> Path:
    """A small copy of a checkpoint to commit (``checkpoints/<task>/``): config.json, normalization.json,
    float16 ``model.safetensors`` without the frozen encoder (it loads from its wheel) and, when given, the
    dataset's ``chip_vla_stats.json``. ``chip-vla eval --checkpoint out`` takes it as it is."""
    ckpt = resolve_checkpoint(src)
    run = load_run_config(ckpt)
    out = save_pretrained(load_policy(ckpt), out, run, dtype=torch.float16)
    if dataset_stats is not None:
        shutil.copyfile(dataset_stats, out / "dataset_stats.json")
    return out


# ----------------------------------------------------------------------------- load
def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory from itself or from a run directory (its ``checkpoints/last``)."""
    path = Path(path)
    if (path / WEIGHTS_NAME).exists() or ((path / CONFIG_NAME).exists() and not (path / CHECKPOINTS).exists()):
        return path
    last = path / CHECKPOINTS / LAST
    if last.exists():
        return last.resolve()
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint or run directory")
    raise CheckpointError(f"{path}: no checkpoint here (expected {WEIGHTS_NAME} or {CHECKPOINTS}/{LAST}/)")


def load_run_config(ckpt: Path) -> RunConfig:
    cfg_path = ckpt / CONFIG_NAME
    run = RunConfig.from_dict(read_json(cfg_path), str(cfg_path))
    if not run.model.resolved:
        raise ConfigError(f"{cfg_path}: model.text_encoder={run.model.text_encoder!r} / "
                          f"model.text_feature_dim={run.model.text_feature_dim} are unresolved in a checkpoint")
    return run


def load_state_dict_checked(path: Path, module: torch.nn.Module) -> None:
    """Load safetensors weights into ``module``; corrupt files and shape mismatches name the tensor."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not path.exists():
        raise CheckpointError(f"{path}: file is missing")
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: corrupt or truncated safetensors file ({e})") from None
    expected = own_state_dict(module)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{path}: tensors do not match {CONFIG_NAME}: missing {missing[:5]}, "
                              f"unexpected {unexpected[:5]}")
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(f"{path}: tensor {k!r} has shape {tuple(state[k].shape)} but the sizes in "
                                  f"{CONFIG_NAME} give {tuple(v.shape)}")
    module.load_state_dict(state, strict=len(expected) == len(module.state_dict()))


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> Any:
    """A :class:`ChipVLAPolicy` (eval mode) from a checkpoint or run directory."""
    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy

    ckpt = resolve_checkpoint(path)
    run = load_run_config(ckpt)
    stats = NormStats.load(ckpt / STATS_NAME)
    policy = ChipVLAPolicy(run.model, stats)
    load_state_dict_checked(ckpt / WEIGHTS_NAME, policy.model)
    return policy.to(device).eval()


# ----------------------------------------------------------------------------- training state
def save_training_state(directory: Path, state: dict[str, Any]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{TRAIN_STATE_NAME}.", dir=directory)
    os.close(fd)
    torch.save(state, tmp)
    os.replace(tmp, directory / TRAIN_STATE_NAME)


def load_training_state(directory: Path) -> dict[str, Any]:
    path = directory / TRAIN_STATE_NAME
    if not path.exists():
        raise CheckpointError(f"{path}: file is missing (the checkpoint has weights only and cannot be resumed)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for damaged pickles / zip archives
        raise CheckpointError(f"{path}: corrupt or truncated training state ({type(e).__name__}: {e})") from None
