"""The chip_vla policy: VL tokens + GR00T N1.5-style flow-matching DiT action head.

Data flow for one chunk (B = batch, H = chunk 16, A = 35, W = hidden_size)::

    images (B, n_cam, 3, h, w) uint8 ─ CNN per camera ─► image tokens (B, n_cam*P, W) ┐
    instruction ─ frozen text encoder (cached) ─► feature (B, D) ─ Linear ─► (B, L, W) ┴► LayerNorm
        ─► VL self-attention ─► VL tokens (B, S, W) ─► cross-attention K/V, computed once
    state (B, 58) ─ normalise ─ per-embodiment MLP ─► state token (B, 1, W)
    for k in 0..3 (t = k/4):  x_t (B, H, A) ─ action encoder(+ sin(t)) + position ─► (B, H, W)
        [state, K future tokens, actions] ─ DiT(AdaLN on t) ─ last H ─ action decoder ─► velocity
        x_{t+1/4} = x_t + velocity / 4
    x_1 ─ un-normalise ─ Gram–Schmidt rot6d ─ clamp compliance / closure ─► action (B, H, 35)

:class:`ChipVLAPolicy` wraps it LeRobot-style: ``forward(batch) -> (loss, logs)``,
``predict_action_chunk``, ``select_action`` and ``reset``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from chip_vla.constants import (
    BATCH_ACTION,
    BATCH_ACTION_PAD,
    BATCH_EMBODIMENT,
    BATCH_IMAGE_FEATURES,
    BATCH_IMAGES,
    BATCH_INSTRUCTION,
    BATCH_STATE,
    BATCH_STATE_HISTORY,
)
from chip_vla.model import flow_matching as fm
from chip_vla.model.configuration_chip_vla import ChipVLAConfig
from chip_vla.model.encoders import ImageTokenizer, InstructionTable
from chip_vla.model.errors import ConfigError, DatasetMismatchError
from chip_vla.model.layers import ActionEncoder, CategorySpecificMLP, DiT, TransformerBlock
from chip_vla.model.processor_chip_vla import ChipVLAProcessor, NormStats


class ChipVLAModel(nn.Module):
    """The network on normalised state/action; see the module docstring for the data flow."""

    def __init__(self, cfg: ChipVLAConfig) -> None:
        super().__init__()
        if not cfg.resolved:
            raise ConfigError("text_encoder / text_feature_dim are unresolved; build the model through "
                              "ChipVLAPolicy (it resolves them) or set both")
        self.cfg = cfg
        W, E = cfg.hidden_size, cfg.num_embodiments
        self.images = ImageTokenizer(cfg)
        self.language = InstructionTable(cfg)
        self.lang_proj = nn.Linear(cfg.text_feature_dim, cfg.lang_tokens * W)
        self.vl_norm = nn.LayerNorm(W)
        self.vl_blocks = nn.ModuleList([TransformerBlock(W, cfg.num_heads, cfg.ff_mult, cfg.dropout)
                                        for _ in range(cfg.vl_self_attention_layers)])
        self.state_encoder = CategorySpecificMLP(E, cfg.state_dim * (1 + len(cfg.state_history)), W, W)
        self.action_encoder = ActionEncoder(cfg.action_dim, W, E)
        self.future_tokens = nn.Parameter(0.02 * torch.randn(cfg.num_future_tokens, W))
        self.action_pos = nn.Parameter(0.02 * torch.randn(cfg.chunk_size, W))
        self.dit = DiT(W, cfg.num_heads, cfg.num_layers, cfg.ff_mult, cfg.dropout)
        self.action_decoder = CategorySpecificMLP(E, W, W, cfg.action_dim)

    # ------------------------------------------------------------------ conditioning (once per chunk)
    def encode_vl(self, images: Tensor, lang_feat: Tensor) -> Tensor:
        """images (B, n_cam, 3, h, w) uint8 (or cached tokens (B, n_cam, P, C) float), lang_feat (B, D) -> (B, S, W)."""
        img = self.images(images) if images.dim() == 5 else self.images.from_features(images)  # (B, n_cam*P, W)
        lang = self.lang_proj(lang_feat.to(img.dtype)).reshape(img.shape[0], self.cfg.lang_tokens, -1)  # (B, L, W)
        x = self.vl_norm(torch.cat([img, lang], dim=1))  # (B, S, W)
        for blk in self.vl_blocks:
            x = blk(x)
        return x

    def condition(self, images: Tensor, lang_feat: Tensor, state_n: Tensor, emb: Tensor) -> tuple[Tensor, list]:
        """State token (B, 1, W) and the cross-attention context; state_n (B, 58 * (1 + n_hist)) normalised."""
        state_tok = self.state_encoder(state_n.unsqueeze(1), emb)  # (B, 1, W)
        return state_tok, self.dit.precompute_context(self.encode_vl(images, lang_feat))

    # ------------------------------------------------------------------ velocity field
    def velocity(self, x_t: Tensor, t_bucket: Tensor, state_tok: Tensor, context: list, emb: Tensor) -> Tensor:
        """x_t (B, H, A), t_bucket (B,) long -> predicted velocity (B, H, A)."""
        B = x_t.shape[0]
        act = self.action_encoder(x_t, t_bucket, emb) + self.action_pos  # (B, H, W)
        fut = self.future_tokens.unsqueeze(0).expand(B, -1, -1)  # (B, K, W)
        seq = torch.cat([state_tok, fut, act], dim=1)  # (B, 1 + K + H, W)
        out = self.dit(seq, t_bucket, context)
        return self.action_decoder(out[:, -self.cfg.chunk_size:], emb)  # (B, H, A)

    # ------------------------------------------------------------------ training / inference
    def compute_loss(self, images: Tensor, lang_feat: Tensor, state_n: Tensor, action_n: Tensor,
                     is_pad: Tensor | None, emb: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Flow-matching loss (masked MSE on the velocity) for one batch of normalised chunks."""
        cfg = self.cfg
        B = action_n.shape[0]
        if is_pad is not None:
            action_n = fill_padded(action_n, is_pad)
        if generator is None:
            noise = torch.randn_like(action_n)  # (B, H, A)
        else:
            noise = torch.randn(action_n.shape, generator=generator).to(action_n)
        t = fm.sample_time(B, alpha=cfg.noise_beta_alpha, beta=cfg.noise_beta_beta, s=cfg.noise_s,
                           generator=generator, device=action_n.device)  # (B,)
        x_t = fm.interpolate(noise, action_n, t)
        state_tok, context = self.condition(images, lang_feat, state_n, emb)
        v = self.velocity(x_t, fm.discretize_time(t, cfg.num_timestep_buckets), state_tok, context, emb)
        return fm.masked_mse(v, fm.target_velocity(noise, action_n), is_pad)

    def sample_actions(self, images: Tensor, lang_feat: Tensor, state_n: Tensor, emb: Tensor,
                       noise: Tensor) -> Tensor:
        """Euler-integrate from ``noise`` (B, H, A) at t = 0 to normalised actions at t = 1."""
        state_tok, context = self.condition(images, lang_feat, state_n, emb)  # once per chunk
        B, n = noise.shape[0], self.cfg.num_inference_steps

        def v(x: Tensor, t: float) -> Tensor:
            bucket = torch.full((B,), int(t * self.cfg.num_timestep_buckets), dtype=torch.long, device=x.device)
            return self.velocity(x, bucket, state_tok, context, emb)

        return fm.euler_integrate(v, noise, n)


def fill_padded(action: Tensor, is_pad: Tensor) -> Tensor:
    """Replace padded steps (B, H) of ``action`` (B, H, A) by the last valid step before them.

    The loss ignores padded steps, but they are part of the noisy input x_t; filling them makes
    training independent of whatever values the dataset put there (the robot holds its last target).
    """
    H = action.shape[1]
    steps = torch.arange(H, device=action.device).expand_as(is_pad)  # (B, H)
    last_valid = torch.where(is_pad, torch.zeros_like(steps), steps).cummax(dim=1).values  # (B, H)
    return torch.gather(action, 1, last_valid.unsqueeze(-1).expand_as(action))


class ChunkPredictor(nn.Module):
    """Raw observation -> physical action chunk; the graph exported to ONNX.

    Inputs: images (B, n_cam, 3, h, w) uint8, state (B, 58) float32, lang_feat (B, D) float32,
    embodiment_id (B,) int64, noise (B, H, 35) float32, and with ``state_history`` in the config
    state_history (B, n_hist, 58) float32. Output: actions (B, H, 35) float32.
    """

    def __init__(self, model: ChipVLAModel, processor: ChipVLAProcessor) -> None:
        super().__init__()
        self.model = model
        self.processor = processor

    def forward(self, images: Tensor, state: Tensor, lang_feat: Tensor, embodiment_id: Tensor,
                noise: Tensor, state_history: Tensor | None = None) -> Tensor:
        state_n = state_input(self.processor, state, state_history)
        action_n = self.model.sample_actions(images, lang_feat, state_n, embodiment_id, noise)
        return self.processor.decode(action_n, state)


def state_input(processor: ChipVLAProcessor, state: Tensor, history: Tensor | None) -> Tensor:
    """Normalised [state_t, state_{t-k1}, ...] (B, 58 * (1 + n_hist)); ``history`` (B, n_hist, 58) or None."""
    s = processor.normalize_state(state)
    if history is None or history.shape[1] == 0:
        return s
    return torch.cat([s, processor.normalize_state(history).flatten(1)], dim=1)


def prepare_history(obs: dict[str, Any], cfg: ChipVLAConfig, state: Tensor) -> Tensor | None:
    """(B, n_hist, 58) past states for a history policy (None without one).

    Missing from the observation (a client that does not send it): the current state repeated, which
    is what training saw at an episode's first frames.
    """
    n = len(cfg.state_history)
    if n == 0:
        return None
    h = obs.get(BATCH_STATE_HISTORY)
    if h is None:
        return state.unsqueeze(1).expand(-1, n, -1).clone()
    h = torch.as_tensor(np.asarray(h) if not torch.is_tensor(h) else h, dtype=torch.float32)
    if h.dim() == 2:
        h = h.unsqueeze(0)
    if tuple(h.shape) != (state.shape[0], n, cfg.state_dim):
        raise DatasetMismatchError(f"observation field {BATCH_STATE_HISTORY!r} has shape {tuple(h.shape)}, expected "
                                   f"({state.shape[0]}, {n}, {cfg.state_dim}) for state_history={cfg.state_history}")
    return h


class ActionQueueMixin:
    """``select_action`` / ``reset`` over ``predict_action_chunk``: execute n_action_steps, re-plan."""

    n_action_steps: int
    _queue: deque

    def reset(self) -> None:
        """Forget queued actions (call at the start of every episode)."""
        self._queue = deque()

    def select_action(self, obs: dict[str, Any], noise: Any = None) -> Tensor:
        """The next action (B, 35), predicting a new chunk when the queue is empty."""
        if not getattr(self, "_queue", None):
            chunk = self.predict_action_chunk(obs, noise=noise)  # type: ignore[attr-defined]  # (B, H, 35)
            self._queue = deque(chunk[:, : self.n_action_steps].transpose(0, 1))
        return self._queue.popleft()


def prepare_observation(obs: dict[str, Any], cfg: ChipVLAConfig) -> tuple[Tensor, Tensor, list[str], Tensor]:
    """Batch an observation dict: (images uint8 (B, n, 3, h, w), state (B, 58), instructions, embodiment (B,)).

    Accepts torch tensors or numpy arrays, batched or single (images (n, 3, h, w), state (58,)),
    ``BATCH_INSTRUCTION`` as a string or list and an optional ``BATCH_EMBODIMENT`` (default 0).
    """
    for key in (BATCH_IMAGES, BATCH_STATE, BATCH_INSTRUCTION):
        if key not in obs:
            raise DatasetMismatchError(f"observation is missing {key!r}; expected keys: "
                                       f"{BATCH_IMAGES}, {BATCH_STATE}, {BATCH_INSTRUCTION} (+ {BATCH_EMBODIMENT})")
    images = torch.as_tensor(np.asarray(obs[BATCH_IMAGES]) if not torch.is_tensor(obs[BATCH_IMAGES])
                             else obs[BATCH_IMAGES])
    state = torch.as_tensor(obs[BATCH_STATE], dtype=torch.float32)
    if images.dim() == 4:
        images, state = images.unsqueeze(0), state.reshape(1, -1)
    want = (cfg.n_cameras, 3, cfg.image_size, cfg.image_size)
    if images.dim() != 5 or tuple(images.shape[1:]) != want:
        raise DatasetMismatchError(f"observation field {BATCH_IMAGES!r} has shape {tuple(images.shape)}, config "
                                   f"expects (B, {', '.join(map(str, want))}) for cameras {cfg.cameras}")
    if images.dtype != torch.uint8:
        raise DatasetMismatchError(f"observation field {BATCH_IMAGES!r} has dtype {images.dtype}, expected uint8")
    B = images.shape[0]
    if tuple(state.shape) != (B, cfg.state_dim):
        raise DatasetMismatchError(f"observation field {BATCH_STATE!r} has shape {tuple(state.shape)}, expected "
                                   f"({B}, {cfg.state_dim})")
    instr = obs[BATCH_INSTRUCTION]
    instr = [instr] * B if isinstance(instr, str) else list(instr)
    if len(instr) != B:
        raise DatasetMismatchError(f"observation field {BATCH_INSTRUCTION!r} has {len(instr)} strings for batch {B}")
    emb = torch.as_tensor(obs.get(BATCH_EMBODIMENT, 0), dtype=torch.long).reshape(-1).expand(B).clone()
    if emb.min() < 0 or emb.max() >= cfg.num_embodiments:
        raise DatasetMismatchError(f"observation field {BATCH_EMBODIMENT!r}={emb.tolist()} outside "
                                   f"[0, {cfg.num_embodiments}) (num_embodiments)")
    return images, state, instr, emb


class ChipVLAPolicy(ActionQueueMixin, nn.Module):
    """The trainable policy: model + processor. Build fresh with :meth:`create`, load with ``load_policy``."""

    def __init__(self, config: ChipVLAConfig, stats: NormStats) -> None:
        super().__init__()
        self.config = config
        self.n_action_steps = config.n_action_steps
        self.model = ChipVLAModel(config)
        self.processor = ChipVLAProcessor(stats, config.state_clip, config.state_min_half_range,
                                          config.relative_positions)
        self.predictor = ChunkPredictor(self.model, self.processor)
        self.reset()

    @classmethod
    def create(cls, config: ChipVLAConfig, stats: NormStats, instructions: list[str] | None = None) -> ChipVLAPolicy:
        """A freshly initialised policy: resolves the text encoder and computes the instruction features."""
        import dataclasses

        from chip_vla.model.encoders import resolve_text_encoder

        kind, dim = resolve_text_encoder(config)
        instr = tuple(dict.fromkeys(instructions if instructions is not None else config.instructions))
        config = dataclasses.replace(config, text_encoder=kind, text_feature_dim=dim, instructions=instr)
        policy = cls(config, stats)
        policy.model.language.fill_from_encoder()
        return policy

    @property
    def stats(self) -> NormStats:
        return self.processor.stats

    @property
    def device(self) -> torch.device:
        return self.model.action_pos.device

    def forward(self, batch: dict[str, Any], generator: torch.Generator | None = None) -> tuple[Tensor, dict]:
        """Training loss on a batch of BATCH_* keys -> (loss, logs)."""
        dev = self.device
        feats = batch.get(BATCH_IMAGE_FEATURES)  # cached frozen-encoder tokens replace the images
        images = (feats if feats is not None else batch[BATCH_IMAGES]).to(dev, non_blocking=True)
        hist = batch.get(BATCH_STATE_HISTORY) if self.config.state_history else None
        state = batch[BATCH_STATE].to(dev, non_blocking=True)
        state_n = state_input(self.processor, state, None if hist is None else hist.to(dev, non_blocking=True))
        action_n = self.processor.normalize_action(batch[BATCH_ACTION].to(dev, non_blocking=True), state)
        is_pad = batch.get(BATCH_ACTION_PAD)
        is_pad = is_pad.to(dev) if is_pad is not None else None
        emb = batch[BATCH_EMBODIMENT].to(dev).long() if BATCH_EMBODIMENT in batch else \
            torch.zeros(images.shape[0], dtype=torch.long, device=dev)
        lang = self.model.language(list(batch[BATCH_INSTRUCTION]))
        loss = self.model.compute_loss(images, lang, state_n, action_n, is_pad, emb, generator=generator)
        return loss, {"loss": float(loss.detach())}

    def language_features(self, instructions: list[str]) -> Tensor:
        """(B, D) instruction features (table lookup; a frozen encoder computes unseen ones)."""
        return self.model.language(instructions)

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> Tensor:
        """Physical action chunk (B, H, 35) float32 on the CPU for an observation dict.

        obs: BATCH_IMAGES uint8 (B, n_cam, 3, h, w), BATCH_STATE (B, 58), BATCH_INSTRUCTION str or
        list[str], optional BATCH_EMBODIMENT int or (B,). noise: optional (B, H, 35) standard
        normal sample (the t = 0 end of the flow); drawn from torch's RNG when None.
        """
        was_training = self.training
        self.eval()
        try:
            images, state, instr, emb = prepare_observation(obs, self.config)
            dev = self.device
            B = images.shape[0]
            if noise is None:
                noise = torch.randn(B, self.config.chunk_size, self.config.action_dim)
            noise = torch.as_tensor(noise, dtype=torch.float32).reshape(B, self.config.chunk_size,
                                                                         self.config.action_dim)
            hist = prepare_history(obs, self.config, state)
            out = self.predictor(images.to(dev), state.to(dev), self.language_features(instr).to(dev),
                                 emb.to(dev), noise.to(dev), None if hist is None else hist.to(dev))
        finally:
            self.train(was_training)
        return out.float().cpu()

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)
