"""Building blocks of the GR00T N1.5-style action head.

* :class:`CategorySpecificLinear` / :class:`CategorySpecificMLP`: one weight matrix per
  embodiment, ``W[num_embodiments, in, out]``, selected by embodiment id.
* :class:`ActionEncoder`: noisy action chunk + sinusoidal encoding of the discretised flow time.
* :class:`DiT`: transformer over [state, future tokens, action tokens] with adaptive layer norm
  on the time embedding; even blocks cross-attend to the vision-language tokens, odd blocks
  self-attend. Cross-attention keys/values depend only on the VL tokens, so they can be
  computed once per chunk (:meth:`DiT.precompute_context`) and reused by every flow step.

Attention is written out (matmul + softmax) so the ONNX export is plain and exact.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class CategorySpecificLinear(nn.Module):
    """``y = x @ W[cat] + b[cat]`` with a separate (in, out) matrix per category."""

    def __init__(self, num_categories: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(torch.randn(num_categories, in_dim, out_dim) / math.sqrt(in_dim))
        self.b = nn.Parameter(torch.zeros(num_categories, out_dim))

    def forward(self, x: Tensor, cat_ids: Tensor) -> Tensor:
        # x: (B, T, in), cat_ids: (B,) -> (B, T, out)
        if torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
            # static graph: gather one matrix per sample (cheap at inference batch sizes)
            return torch.bmm(x, self.W[cat_ids]) + self.b[cat_ids].unsqueeze(1)
        # eager: one matmul per category present (a batch rarely mixes many embodiments), avoiding
        # a (B, in, out) gather whose backward dominates the step time
        ids = cat_ids.unique()
        if ids.numel() == 1:
            e = int(ids)
            return x @ self.W[e] + self.b[e]
        out = x.new_empty(*x.shape[:-1], self.W.shape[-1])
        for e in ids.tolist():
            sel = cat_ids == e
            out[sel] = x[sel] @ self.W[e] + self.b[e]
        return out


class CategorySpecificMLP(nn.Module):
    """Two category-specific linear layers with a ReLU between."""

    def __init__(self, num_categories: int, in_dim: int, hidden_dim: int, out_dim: int) -> None:
        super().__init__()
        self.layer1 = CategorySpecificLinear(num_categories, in_dim, hidden_dim)
        self.layer2 = CategorySpecificLinear(num_categories, hidden_dim, out_dim)

    def forward(self, x: Tensor, cat_ids: Tensor) -> Tensor:
        return self.layer2(F.relu(self.layer1(x, cat_ids)), cat_ids)


def sinusoidal_encoding(timesteps: Tensor, dim: int) -> Tensor:
    """(...,) integer or float timesteps -> (..., dim) ``[sin(t w_i), cos(t w_i)]``, w_i = 1e4^(-i/half)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=timesteps.device) / half)
    angles = timesteps.to(torch.float32).unsqueeze(-1) * freqs  # (..., half)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class ActionEncoder(nn.Module):
    """GR00T's multi-embodiment action encoder: W3(swish(W2([W1 a, sin(tau)])))."""

    def __init__(self, action_dim: int, width: int, num_embodiments: int) -> None:
        super().__init__()
        self.width = width
        self.W1 = CategorySpecificLinear(num_embodiments, action_dim, width)
        self.W2 = CategorySpecificLinear(num_embodiments, 2 * width, width)
        self.W3 = CategorySpecificLinear(num_embodiments, width, width)

    def forward(self, actions: Tensor, t_bucket: Tensor, cat_ids: Tensor) -> Tensor:
        # actions: (B, H, A), t_bucket: (B,) long -> (B, H, W)
        a = self.W1(actions, cat_ids)  # (B, H, W)
        tau = sinusoidal_encoding(t_bucket, self.width).unsqueeze(1).expand_as(a)  # (B, H, W)
        x = F.silu(self.W2(torch.cat([a, tau], dim=-1), cat_ids))
        return self.W3(x, cat_ids)


class TimestepEncoder(nn.Module):
    """Discretised time -> (B, W) embedding (sinusoidal 256 -> MLP), the DiT's AdaLN input."""

    def __init__(self, width: int, freq_dim: int = 256) -> None:
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t_bucket: Tensor) -> Tensor:
        return self.mlp(sinusoidal_encoding(t_bucket, self.freq_dim))


class Attention(nn.Module):
    """Multi-head attention; keys/values may come from a precomputed context."""

    def __init__(self, width: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = width // num_heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)
        self.drop = nn.Dropout(dropout)

    def project_kv(self, ctx: Tensor) -> tuple[Tensor, Tensor]:
        """(B, S, W) -> keys, values (B, heads, S, head_dim)."""
        B, S, _ = ctx.shape
        kv = self.kv(ctx).reshape(B, S, 2, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        return kv[0], kv[1]

    def forward(self, x: Tensor, kv: tuple[Tensor, Tensor] | None = None) -> Tensor:
        # x: (B, T, W); kv=None means self-attention
        B, T, W = x.shape
        k, v = self.project_kv(x) if kv is None else kv
        q = self.q(x).reshape(B, T, self.num_heads, self.head_dim).transpose(1, 2)  # (B, h, T, d)
        att = torch.softmax(q @ k.transpose(-1, -2) * (1.0 / math.sqrt(self.head_dim)), dim=-1)  # (B, h, T, S)
        y = (self.drop(att) @ v).transpose(1, 2).reshape(B, T, W)
        return self.out(y)


class FeedForward(nn.Module):
    def __init__(self, width: int, mult: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, mult * width), nn.GELU(approximate="tanh"),
                                 nn.Dropout(dropout), nn.Linear(mult * width, width))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class AdaLayerNorm(nn.Module):
    """LayerNorm without affine, then ``x (1 + scale(temb)) + shift(temb)``."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.linear = nn.Linear(width, 2 * width)
        self.norm = nn.LayerNorm(width, elementwise_affine=False)

    def forward(self, x: Tensor, temb: Tensor) -> Tensor:
        scale, shift = self.linear(F.silu(temb)).chunk(2, dim=-1)  # (B, W) each
        return self.norm(x) * (1.0 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class DiTBlock(nn.Module):
    """AdaLN -> (cross- or self-) attention -> LayerNorm -> feed-forward, both residual."""

    def __init__(self, width: int, num_heads: int, ff_mult: int, dropout: float, cross: bool) -> None:
        super().__init__()
        self.cross = cross
        self.norm1 = AdaLayerNorm(width)
        self.attn = Attention(width, num_heads, dropout)
        self.norm2 = nn.LayerNorm(width)
        self.ff = FeedForward(width, ff_mult, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, temb: Tensor, kv: tuple[Tensor, Tensor] | None) -> Tensor:
        x = x + self.drop(self.attn(self.norm1(x, temb), kv if self.cross else None))
        return x + self.ff(self.norm2(x))


class DiT(nn.Module):
    """Diffusion transformer of GR00T N1.5 with interleaved cross/self attention."""

    def __init__(self, width: int, num_heads: int, num_layers: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.time_encoder = TimestepEncoder(width)
        self.blocks = nn.ModuleList(
            [DiTBlock(width, num_heads, ff_mult, dropout, cross=(i % 2 == 0)) for i in range(num_layers)]
        )
        self.norm_out = nn.LayerNorm(width, elementwise_affine=False)
        self.proj_out_1 = nn.Linear(width, 2 * width)
        self.proj_out_2 = nn.Linear(width, width)

    def precompute_context(self, vl_tokens: Tensor) -> list[tuple[Tensor, Tensor] | None]:
        """Keys/values of every cross-attention block for ``vl_tokens`` (B, S, W), once per chunk."""
        return [blk.attn.project_kv(vl_tokens) if blk.cross else None for blk in self.blocks]

    def forward(self, x: Tensor, t_bucket: Tensor, context: list[tuple[Tensor, Tensor] | None]) -> Tensor:
        # x: (B, T, W) sequence, t_bucket: (B,) long -> (B, T, W)
        temb = self.time_encoder(t_bucket)  # (B, W)
        for blk, kv in zip(self.blocks, context, strict=True):
            x = blk(x, temb, kv)
        shift, scale = self.proj_out_1(F.silu(temb)).chunk(2, dim=-1)
        x = self.norm_out(x) * (1.0 + scale.unsqueeze(1)) + shift.unsqueeze(1)
        return self.proj_out_2(x)


class TransformerBlock(nn.Module):
    """Plain pre-LN self-attention block (the VL self-attention stack)."""

    def __init__(self, width: int, num_heads: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = Attention(width, num_heads, dropout)
        self.norm2 = nn.LayerNorm(width)
        self.ff = FeedForward(width, ff_mult, dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.ff(self.norm2(x))
