"""Flow-matching maths of the action head (stateless; GR00T N1.5 convention).

Convention
----------
* ``t = 0`` is **noise**, ``t = 1`` is the **action** (the opposite of openpi / LeRobot's pi0,
  where t = 1 is noise).
* Path: ``x_t = (1 - t) * noise + t * action``; the target velocity is ``dx_t/dt = action - noise``.
* Training time: ``t = (s - u) / s`` with ``u ~ Beta(alpha, beta)`` (GR00T: alpha 1.5, beta 1,
  s 0.999), so t lies in ``[(s - 1) / s, 1]`` and ``P(t <= x) = 1 - (s (1 - x))^alpha`` for beta 1:
  noisy times are sampled more often.
* The network sees ``t`` discretised to ``floor(t * buckets)`` clamped to ``[0, buckets - 1]``.
* Inference: ``num_steps`` forward-Euler steps from ``t = 0`` (noise) to ``t = 1``, evaluating
  the velocity at ``t_k = k / num_steps``.
* Loss: squared error averaged over the *valid* (not padded) elements only.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor


def sample_time(batch_size: int, *, alpha: float = 1.5, beta: float = 1.0, s: float = 0.999,
                generator: torch.Generator | None = None, device: torch.device | str = "cpu") -> Tensor:
    """(B,) training times ``t = (s - Beta(alpha, beta)) / s``.

    The Beta sample is drawn through two Gamma variates with ``generator`` (torch.distributions
    cannot take a generator), so a seeded generator gives reproducible times.
    """
    ga = _sample_gamma(alpha, batch_size, generator)
    gb = _sample_gamma(beta, batch_size, generator)
    u = ga / (ga + gb)  # (B,) ~ Beta(alpha, beta)
    return ((s - u) / s).to(device=device, dtype=torch.float32)


def _sample_gamma(shape_k: float, n: int, generator: torch.Generator | None) -> Tensor:
    """Gamma(k, 1) samples by Marsaglia–Tsang (k >= 1; boosted for k < 1), on the CPU."""
    k = float(shape_k)
    boost = None
    if k < 1.0:
        boost = torch.rand(n, generator=generator, dtype=torch.float64) ** (1.0 / k)
        k += 1.0
    d = k - 1.0 / 3.0
    c = 1.0 / (9.0 * d) ** 0.5
    out = torch.empty(n, dtype=torch.float64)
    todo = torch.arange(n)
    while todo.numel():
        m = todo.numel()
        x = torch.randn(m, generator=generator, dtype=torch.float64)
        v = (1.0 + c * x) ** 3
        u = torch.rand(m, generator=generator, dtype=torch.float64)
        ok = (v > 0) & (torch.log(u) < 0.5 * x * x + d - d * v + d * torch.log(v.clamp_min(1e-300)))
        out[todo[ok]] = d * v[ok]
        todo = todo[~ok]
    if boost is not None:
        out = out * boost
    return out


def discretize_time(t: Tensor, num_buckets: int) -> Tensor:
    """Continuous t -> integer bucket ``floor(t * num_buckets)`` clamped to [0, num_buckets - 1]."""
    return torch.clamp(torch.floor(t * num_buckets), 0, num_buckets - 1).to(torch.long)


def interpolate(noise: Tensor, action: Tensor, t: Tensor) -> Tensor:
    """``x_t = (1 - t) noise + t action``; t is (B,) and broadcasts over the trailing axes."""
    t = t.reshape(t.shape[0], *([1] * (action.dim() - 1)))
    return (1.0 - t) * noise + t * action


def target_velocity(noise: Tensor, action: Tensor) -> Tensor:
    """The velocity of the straight path, ``action - noise``."""
    return action - noise


def masked_mse(pred: Tensor, target: Tensor, is_pad: Tensor | None) -> Tensor:
    """Mean squared error over the elements whose step is not padding.

    pred, target: (B, H, D); is_pad: (B, H) bool, True where the step lies past the episode end.
    Returns 0 (with a gradient path) when every step is padded.
    """
    se = (pred - target) ** 2  # (B, H, D)
    if is_pad is None:
        return se.mean()
    valid = (~is_pad).to(se.dtype).unsqueeze(-1).expand_as(se)  # (B, H, D)
    return (se * valid).sum() / valid.sum().clamp_min(1.0)


def euler_integrate(velocity_fn: Callable[[Tensor, float], Tensor], x0: Tensor, num_steps: int) -> Tensor:
    """Integrate ``dx/dt = velocity_fn(x, t)`` from t = 0 (``x0``, the noise) to t = 1.

    ``velocity_fn`` receives the current sample and the float time ``k / num_steps``.
    """
    if num_steps <= 0:
        raise ValueError(f"num_steps={num_steps} must be positive")
    dt = 1.0 / num_steps
    x = x0
    for k in range(num_steps):
        x = x + dt * velocity_fn(x, k * dt)
    return x
