"""A learning test: the state history separates two situations that a single frame cannot (synthetic data).

Two classes share the same image and the same current state; only the state 5 frames back differs
(like an early squat and a lift frame). The target chunk moves the left wrist up in one class and
down in the other. With ``state_history=(5,)`` the policy learns it; without, it cannot do better
than the mean of the two (the same steps, seed and model otherwise).
"""

from __future__ import annotations

import numpy as np
import torch

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.model.configuration_chip_vla import ChipVLAConfig
from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
from chip_vla.model.processor_chip_vla import NormStats

TINY = dict(image_size=16, cnn_channels=(8, 8), image_tokens_per_camera=4, hidden_size=32, num_heads=2,
            num_layers=2, ff_mult=2, num_future_tokens=2, lang_tokens=1, dropout=0.0, random_shift_px=0,
            text_encoder="learned", learned_text_dim=8)
POS = layout.ACTION["left_wrist.pos"]


def _template() -> np.ndarray:
    a = np.zeros(layout.ACTION_DIM, np.float32)
    for f in layout.ACTION_FIELDS:
        if f.name.endswith(".rot6d"):
            a[f.slice] = [1, 0, 0, 0, 1, 0]
    a[layout.ACTION_COMPLIANCE] = 0.01
    a[layout.ACTION_HANDS] = 0.5
    return a


def _batch(n: int, rng: np.random.Generator) -> dict:
    cls = rng.integers(0, 2, n)
    state = (0.01 * rng.standard_normal((n, layout.STATE_DIM))).astype(np.float32)  # the same for both classes
    hist = state[:, None].repeat(1, 1).copy()
    hist[:, 0, 0] += np.where(cls == 1, 0.5, -0.5)  # only the past differs
    act = np.tile(_template(), (n, C.CHUNK, 1))
    act[:, :, POS.start + 2] = np.where(cls == 1, 0.1, -0.1)[:, None]  # wrist z: up or down [m]
    return {C.BATCH_IMAGES: torch.zeros(n, 2, 3, 16, 16, dtype=torch.uint8), C.BATCH_STATE: torch.from_numpy(state),
            C.BATCH_STATE_HISTORY: torch.from_numpy(hist), C.BATCH_ACTION: torch.from_numpy(act),
            C.BATCH_INSTRUCTION: ["x"] * n}


def _stats() -> NormStats:
    a = _template()
    lo, hi = a.astype(np.float64).copy(), a.astype(np.float64).copy()
    lo[POS.start + 2], hi[POS.start + 2] = -0.1, 0.1
    return NormStats(-np.ones(layout.STATE_DIM), np.ones(layout.STATE_DIM), lo, hi)


def _train_and_score(history: tuple[int, ...]) -> float:
    torch.manual_seed(0)
    policy = ChipVLAPolicy.create(ChipVLAConfig(**TINY, state_history=history), _stats(), ["x"])
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=2e-3)
    rng = np.random.default_rng(0)
    policy.train()
    for _ in range(250):
        loss, _ = policy(_batch(32, rng))
        opt.zero_grad()
        loss.backward()
        opt.step()
    test = _batch(64, np.random.default_rng(1))
    obs = {k: test[k] for k in (C.BATCH_IMAGES, C.BATCH_STATE, C.BATCH_INSTRUCTION)}
    obs[C.BATCH_STATE_HISTORY] = test[C.BATCH_STATE_HISTORY]
    pred = policy.predict_action_chunk(obs, noise=torch.zeros(64, C.CHUNK, layout.ACTION_DIM))
    err = pred[:, :, POS.start + 2] - test[C.BATCH_ACTION][:, :, POS.start + 2]
    return float((err ** 2).mean())


def test_history_separates_states_a_single_frame_cannot() -> None:
    torch.set_num_threads(1)
    with_hist, without = _train_and_score((5,)), _train_and_score(())
    assert without > 0.5 * 0.1 ** 2  # a single frame: no better than guessing between +-0.1 m
    assert with_hist < 0.1 * without  # measured: see the test's output with -s
    print(f"wrist-z MSE with history {with_hist:.2e} m^2, without {without:.2e} m^2")
