"""ONNX export of the whole chunk prediction, and an onnxruntime policy that is a drop-in for the torch one.

The exported graph is :class:`~chip_vla.model.modeling_chip_vla.ChunkPredictor`: normalisation,
VL tokens (once), the ``num_inference_steps`` Euler steps, un-normalisation, Gram–Schmidt and
clamping. Inputs (batch axis dynamic)::

    images         uint8   (B, n_cam, 3, h, w)
    state          float32 (B, 58)
    lang_feat      float32 (B, D)     instruction feature (table in the sidecar JSON)
    embodiment_id  int64   (B,)
    noise          float32 (B, H, 35) the t = 0 sample, so torch and ONNX can be compared exactly
    state_history  float32 (B, n_hist, 58) only when the config has a ``state_history``
    -> actions     float32 (B, H, 35)

With ``vision_backbone="effnet"`` the frozen EfficientNet-Lite0 is inside the graph (one graph:
uint8 stereo pair in, chunk out). :func:`cached_onnx` keys its export by the SHA-256 of the weights
file (kept in the sidecar), not by file times, so a fresh clone re-uses nothing stale.

The text encoder is not in the graph: the sidecar ``<out>.json`` holds the config, the
normalisation ranges and the feature of every instruction the checkpoint knows.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from chip_vla.model.checkpoint import (
    WEIGHTS_NAME,
    atomic_write_bytes,
    load_policy,
    read_json,
    resolve_checkpoint,
    write_json,
)
from chip_vla.model.configuration_chip_vla import ChipVLAConfig, config_from_dict, config_to_dict
from chip_vla.model.errors import CheckpointError, UnknownInstructionError
from chip_vla.model.modeling_chip_vla import (
    ActionQueueMixin,
    ChipVLAPolicy,
    prepare_history,
    prepare_observation,
)
from chip_vla.model.processor_chip_vla import NormStats

INPUT_NAMES = ["images", "state", "lang_feat", "embodiment_id", "noise"]
OUTPUT_NAMES = ["actions"]
OPSET = 17


def sidecar_path(onnx_path: str | Path) -> Path:
    return Path(str(onnx_path) + ".json")


def input_names(cfg: ChipVLAConfig) -> list[str]:
    return INPUT_NAMES + (["state_history"] if cfg.state_history else [])


def example_inputs(cfg: ChipVLAConfig, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    hist = (torch.randn(batch, len(cfg.state_history), cfg.state_dim, generator=g),) if cfg.state_history else ()
    return (*(
        torch.randint(0, 256, (batch, cfg.n_cameras, 3, cfg.image_size, cfg.image_size), generator=g,
                      dtype=torch.uint8),
        torch.randn(batch, cfg.state_dim, generator=g),
        torch.randn(batch, cfg.text_feature_dim, generator=g),
        torch.zeros(batch, dtype=torch.long),
        torch.randn(batch, cfg.chunk_size, cfg.action_dim, generator=g),
    ), *hist)


def export_onnx(policy: ChipVLAPolicy, out: str | Path, check: bool = True) -> dict[str, Any]:
    """Export ``policy`` to ``out`` (+ ``out.json``); returns a report with the torch/ONNX max abs diff."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    policy = policy.cpu().eval()
    cfg = policy.config
    inputs = example_inputs(cfg)
    tmp = out.with_name(f".{out.name}.tmp")
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", category=DeprecationWarning)  # the legacy exporter is the one we want
        warnings.simplefilter("ignore", category=torch.jit.TracerWarning)  # shape checks traced as constants
        names = input_names(cfg)
        torch.onnx.export(policy.predictor, inputs, str(tmp), input_names=names, output_names=OUTPUT_NAMES,
                          dynamic_axes={n: {0: "batch"} for n in names + OUTPUT_NAMES}, opset_version=OPSET,
                          dynamo=False)
    atomic_write_bytes(out, tmp.read_bytes())
    tmp.unlink(missing_ok=True)
    table = policy.model.language.table.detach().cpu().numpy()
    meta = {
        "format": "chip_vla.onnx_policy/1",
        "config": config_to_dict(cfg),
        "normalization": policy.stats.to_dict(),
        "instructions": {s: table[i].tolist() for i, s in enumerate(cfg.instructions)},
        "inputs": input_names(cfg),
        "outputs": OUTPUT_NAMES,
    }
    write_json(sidecar_path(out), meta)
    report: dict[str, Any] = {"onnx": str(out), "sidecar": str(sidecar_path(out))}
    if check:
        report["max_abs_diff"] = parity(policy, OnnxPolicy.load(out), batch=2)
    return report


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """``chip-vla export-onnx``: load a checkpoint (or run dir) and export it."""
    return export_onnx(load_policy(checkpoint), out)


ONNX_CACHE_NAME = "policy.onnx"  # the cached export inside a checkpoint directory
PARITY_TOL = 1e-3  # max abs difference (actions, un-normalised) accepted between torch and ONNX


def cached_onnx(checkpoint: str | Path, tol: float = PARITY_TOL) -> Path:
    """The ONNX export of a checkpoint (or run dir), made once and kept as ``<checkpoint>/policy.onnx``.

    Re-exported when the weights' SHA-256 differs from the one the export recorded. The export's torch/ONNX parity is
    checked and kept in the sidecar (``parity_max_abs_diff``); above ``tol`` it is refused
    (:class:`CheckpointError`: run the torch runtime instead).
    """
    ckpt = resolve_checkpoint(checkpoint)
    out = ckpt / ONNX_CACHE_NAME
    weights = ckpt / WEIGHTS_NAME
    side = sidecar_path(out)
    digest = _sha256(weights) if weights.exists() else None
    if out.exists() and side.exists():
        meta = read_json(side)
        diff = meta.get("parity_max_abs_diff")
        if meta.get("weights_sha256") == digest and diff is not None and diff <= tol:
            return out
    try:
        report = export_onnx(load_policy(ckpt), out)
    except OSError as e:  # a read-only checkpoint directory
        raise CheckpointError(f"{out}: cannot write the ONNX export next to the checkpoint ({e}); "
                              f"use --runtime torch, or copy the checkpoint somewhere writable") from e
    meta = read_json(side)
    meta["parity_max_abs_diff"] = report["max_abs_diff"]
    meta["weights_sha256"] = digest
    write_json(side, meta)
    if report["max_abs_diff"] > tol:
        raise CheckpointError(f"{out}: the ONNX export differs from the torch checkpoint by "
                              f"{report['max_abs_diff']:.2e} (> {tol:g}); use --runtime torch")
    return out


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@torch.no_grad()
def parity(policy: ChipVLAPolicy, onnx_policy: OnnxPolicy, batch: int = 2, seed: int = 1) -> float:
    """Max abs difference between torch and ONNX chunks on the same random inputs and noise."""
    inputs = example_inputs(policy.config, batch=batch, seed=seed)
    ref = policy.predictor(*inputs).numpy()
    got = onnx_policy.run(*(t.numpy() for t in inputs))
    return float(np.max(np.abs(ref - got)))


class OnnxPolicy(ActionQueueMixin):
    """onnxruntime policy with the torch policy's ``predict_action_chunk`` / ``select_action`` / ``reset``."""

    def __init__(self, onnx_path: str | Path, meta: dict[str, Any], threads: int = 1) -> None:
        import onnxruntime as ort

        side = str(sidecar_path(onnx_path))
        self.config: ChipVLAConfig = config_from_dict(ChipVLAConfig, meta["config"], f"{side} (config)")
        self.stats = NormStats.from_dict(meta["normalization"], f"{side} (normalization)")
        self.instructions: dict[str, np.ndarray] = {s: np.asarray(v, dtype=np.float32)
                                                    for s, v in meta["instructions"].items()}
        self.n_action_steps = self.config.n_action_steps
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self.session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own Fail / InvalidProtobuf types
            raise CheckpointError(f"{onnx_path}: cannot load ONNX model ({type(e).__name__}: {e})") from None
        self._encoder = None
        self.reset()

    @classmethod
    def load(cls, onnx_path: str | Path, threads: int = 1) -> OnnxPolicy:
        side = sidecar_path(onnx_path)
        if not Path(onnx_path).exists():
            raise CheckpointError(f"{onnx_path}: file is missing")
        meta = read_json(side)
        for key in ("config", "normalization", "instructions"):
            if key not in meta:
                raise CheckpointError(f"{side}: missing field {key!r}")
        return cls(onnx_path, meta, threads=threads)

    def language_features(self, instructions: list[str]) -> np.ndarray:
        missing = [s for s in dict.fromkeys(instructions) if s not in self.instructions]
        if missing:
            self._encode_missing(missing)
        return np.stack([self.instructions[s] for s in instructions]).astype(np.float32)

    def _encode_missing(self, missing: list[str]) -> None:
        from chip_vla.model.encoders import load_text_encoder, minilm_available

        cfg = self.config
        if cfg.text_encoder == "learned" or (cfg.text_encoder == "minilm" and not minilm_available()):
            raise UnknownInstructionError(
                f"instruction {missing[0]!r} has no embedding in this export (text_encoder={cfg.text_encoder!r}); "
                "known instructions are: " + "; ".join(repr(s) for s in self.instructions))
        if self._encoder is None:
            self._encoder = load_text_encoder(cfg)
        for s, f in zip(missing, self._encoder.encode(missing).numpy(), strict=True):
            self.instructions[s] = f

    def run(self, images: np.ndarray, state: np.ndarray, lang_feat: np.ndarray, embodiment_id: np.ndarray,
            noise: np.ndarray, state_history: np.ndarray | None = None) -> np.ndarray:
        """The raw graph call on numpy inputs (see the module docstring for shapes)."""
        feeds = dict(zip(INPUT_NAMES, (images, state.astype(np.float32), lang_feat.astype(np.float32),
                                       embodiment_id.astype(np.int64), noise.astype(np.float32)), strict=True))
        if self.config.state_history:
            feeds["state_history"] = np.asarray(state_history, np.float32)
        return self.session.run(OUTPUT_NAMES, feeds)[0]

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> torch.Tensor:
        """Same contract as :meth:`ChipVLAPolicy.predict_action_chunk`: (B, H, 35) float32 tensor."""
        images, state, instr, emb = prepare_observation(obs, self.config)
        B, H, A = images.shape[0], self.config.chunk_size, self.config.action_dim
        noise = torch.randn(B, H, A) if noise is None else torch.as_tensor(noise, dtype=torch.float32)
        hist = prepare_history(obs, self.config, state)
        out = self.run(images.numpy(), state.numpy(), self.language_features(instr), emb.numpy(),
                       noise.reshape(B, H, A).numpy(), None if hist is None else hist.numpy())
        return torch.from_numpy(out)


def load_any_policy(path: str | Path, device: str = "cpu") -> ChipVLAPolicy | OnnxPolicy:
    """A ``.onnx`` file -> :class:`OnnxPolicy`; a checkpoint or run directory -> :class:`ChipVLAPolicy`."""
    if str(path).endswith(".onnx"):
        return OnnxPolicy.load(path)
    return load_policy(path, device=device)


