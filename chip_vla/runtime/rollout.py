"""Autonomous rollout: a chunked VLA policy driving the compliant controller through a task.

:class:`PolicyRunner` is the action source the evaluator (``chip_vla.tasks.evaluate``) runs for a
learned policy. Every ``n_action_steps`` policy steps (default 8 of the 16-step chunk, 0.4 s) it
renders the binocular pair — only then: between queries the sim runs without cameras — brings it
to the policy's pixels through the one image path (:func:`chip_vla.runtime.sim.policy_pixels.policy_view`:
render size → the training dataset's stored size → the policy's ``image_size``, the chain training
frames went through), and asks the chunk source for ``(H, 35)`` actions. A policy with a state
history (``state_history`` in its config) gets the measured states of the last steps too (the
first state repeated before the episode had them, as in training). :class:`~chip_vla.runtime.chunking.ChunkExecutor` executes
the chunk (optional temporal ensembling); the env interpolates the targets from 20 Hz to the
100 Hz controller and passes compliance, closure and base commands on every control step.

Chunk sources (anything with ``predict_action_chunk(obs, noise) -> (1, H, 35)``): a torch
checkpoint or ONNX export in process (:func:`chip_vla.model.onnx_policy.load_any_policy`), chip_vla's
policy server (:class:`~chip_vla.runtime.serving.policy_client.PolicyClient`), Isaac-GR00T's inference
service (:class:`~chip_vla.runtime.serving.gr00t_client.Gr00tChipPolicy`).

Robustness: a prediction that fails (exception, timeout, server gone) or is invalid (wrong
shape, NaN, undecodable rot6d) is logged and counted; the runner holds the last valid plan (and
before the first one, the robot's current pose) and asks again one horizon later.

Determinism: the flow-matching noise is drawn from ``numpy.random.default_rng(seed)`` per
episode, so the same checkpoint and seed give the same episode.

Layout checks (:func:`check_schema`, before the first step): state / action width, the cameras
the sim renders, the chunk length, and that the checkpoint was trained on the task's instruction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from chip_vla import layout
from chip_vla.constants import (
    BATCH_IMAGES,
    BATCH_INSTRUCTION,
    BATCH_STATE,
    BATCH_STATE_HISTORY,
    CAMERA_NAMES,
    FPS,
)
from chip_vla.runtime.chunking import ChunkConfig, ChunkExecutor
from chip_vla.runtime.control.types import BaseCommand, ControlInput
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.serving.policy_protocol import Schema


class RolloutError(ChipRuntimeError, ValueError):
    """A policy that cannot run on this task (layout, cameras, instruction); raised before the first step."""


@dataclass(frozen=True)
class RunnerConfig:
    """How the runner executes a chunk policy."""

    n_action_steps: int | None = None  # policy steps executed per query; None: the policy's own (8)
    ensemble_k: float | None = None  # temporal ensembling weight exp(-k * age); None: off
    compliance_override: tuple[float, float] | None = None  # fixed 1/k per hand [m/N] (ablations)
    allow_unseen_task: bool = False  # run a task whose instruction the checkpoint was not trained on
    # predict in a worker thread while the current plan executes (a robot's control loop must not wait for
    # the VLA); the chunk is aligned to the time of its observation. False (sim): deterministic, in step.
    asynchronous: bool = False

    def __post_init__(self) -> None:
        if self.compliance_override is not None:
            lo, hi = layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX
            if len(self.compliance_override) != 2 or not all(lo <= c <= hi for c in self.compliance_override):
                raise ValueError(f"RunnerConfig.compliance_override must be two 1/k values in [{lo}, {hi}] m/N, "
                                 f"got {self.compliance_override}")


def check_schema(schema: Schema, instruction: str, task_id: str, source: str, allow_unseen_task: bool = False) -> None:
    """Raise :class:`RolloutError` if the policy described by ``schema`` cannot run this task."""
    if schema.state_dim != layout.STATE_DIM or schema.action_dim != layout.ACTION_DIM:
        raise RolloutError(f"{source}: the policy takes a {schema.state_dim}-float state and predicts "
                           f"{schema.action_dim}-float actions; chip_vla's layouts are {layout.STATE_DIM} / "
                           f"{layout.ACTION_DIM} (DESIGN.md). Fine-tune on a chip_vla dataset (chip-vla ingest "
                           f"maps foreign layouts).")
    missing = [c for c in schema.cameras if c not in CAMERA_NAMES]
    if not schema.cameras or missing:
        raise RolloutError(f"{source}: the policy's cameras {list(schema.cameras)} include {missing or 'none'} that "
                           f"the sim does not render; it renders {list(CAMERA_NAMES)}")
    if schema.chunk < 1:
        raise RolloutError(f"{source}: chunk length {schema.chunk}; expected >= 1")
    if schema.instructions and instruction not in schema.instructions and not allow_unseen_task:
        known = "; ".join(repr(s) for s in schema.instructions)
        raise RolloutError(f"{source}: task {task_id!r} (instruction {instruction!r}) was not in the checkpoint's "
                           f"training data (it knows: {known}). Evaluate a task it was trained on, or pass "
                           f"--allow-unseen-task to try anyway.")


class PolicyRunner:
    """The evaluator's action source for a chunk policy (see module doc)."""

    needs_images = False  # the runner renders on its own, only when it queries

    def __init__(self, source: Any, schema: Schema, name: str, config: RunnerConfig | None = None) -> None:
        self.source = source
        self.schema = schema
        self.name = name
        self.cfg = config or RunnerConfig()
        n = self.cfg.n_action_steps or min(8, schema.chunk)
        self.chunk_cfg = ChunkConfig(chunk=schema.chunk, n_action_steps=n, policy_dt=1.0 / FPS,
                                     ensemble_k=self.cfg.ensemble_k)
        self.executor = ChunkExecutor(self.chunk_cfg)
        self.env = None
        self.phase = "policy"
        self.last_images: dict[str, np.ndarray] = {}
        self.last_query_step = -1
        self.warmup_ms: float | None = None
        self._pool = None
        self._pending = None
        cfg = getattr(source, "config", None)
        self.stored_size = getattr(cfg, "stored_image_size", None)
        self.history = tuple(int(k) for k in (getattr(cfg, "state_history", ()) or ()))
        self._states: list[np.ndarray] = []

    # ------------------------------------------------------------------ evaluator interface
    def reset(self, env, seed: int) -> None:
        self.env = env
        check_schema(self.schema, env.spec.instruction, env.spec.id, self.name, self.cfg.allow_unseen_task)
        self.executor.reset()
        self._pending = None
        self._states = []
        self.rng = np.random.default_rng(int(seed))
        self.latencies_ms: list[float] = []
        self.errors: list[str] = []
        self.queries = 0
        self._hold = self._current_pose_action()
        if self.warmup_ms is None:  # first call of a torch / onnxruntime graph is several times slower
            self.warmup_ms = self._warmup(env)
        if hasattr(self.source, "reset"):
            try:
                self.source.reset()
            except Exception as e:  # noqa: BLE001 - a server that cannot reset still serves predictions
                self.errors.append(f"reset: {type(e).__name__}: {e}")

    def select_action(self, obs) -> np.ndarray:
        t = self.env.steps / FPS
        if self.history:
            self._states.append(np.asarray(obs.state, np.float32))
            del self._states[:-(max(self.history) + 1)]
        if self._pending is not None and self._pending[0].done():
            fut, t_obs = self._pending
            self._pending = None
            self._accept(*fut.result(), t_obs)
        if self._pending is None and self.executor.needs_query(t):
            self._query(obs, t)
        a = self.executor.action(t)
        a = self._hold.copy() if a is None else np.asarray(a, np.float64).copy()
        if self.cfg.compliance_override is not None:
            a[layout.ACTION_COMPLIANCE] = self.cfg.compliance_override
        return a

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # ------------------------------------------------------------------ internals
    def observation(self, obs) -> dict[str, Any]:
        """The policy's observation dict for the env's current state (one sample, unbatched)."""
        from chip_vla.runtime.sim.policy_pixels import policy_view

        pair = self.env.render_stereo()
        self.last_images, self.last_query_step = pair, self.env.steps
        imgs = policy_view(pair, self.schema.cameras, self.schema.image_size, self.stored_size)
        out = {BATCH_IMAGES: imgs, BATCH_STATE: np.asarray(obs.state, np.float32), BATCH_INSTRUCTION: obs.instruction}
        if self.history:
            past = self._states or [np.asarray(obs.state, np.float32)]
            out[BATCH_STATE_HISTORY] = np.stack([past[max(len(past) - 1 - k, 0)] for k in self.history])
        return out

    def _query(self, obs, t: float) -> None:
        """Ask for a chunk for the observation at ``t``: now (sim), or in a worker thread (asynchronous)."""
        self.queries += 1
        noise = self.rng.standard_normal((1, self.schema.chunk, layout.ACTION_DIM)).astype(np.float32)
        try:
            batch = self.observation(obs)  # a camera that fails (robot) is a failed query too
        except Exception as e:  # noqa: BLE001
            self._accept(None, f"{type(e).__name__}: {e}", 0.0, t)
            return
        if not self.cfg.asynchronous:
            self._accept(*self._predict(batch, noise), t)
            return
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy")
        self._pending = (self._pool.submit(self._predict, batch, noise), t)

    def _predict(self, batch: dict[str, Any], noise: np.ndarray) -> tuple[np.ndarray | None, str | None, float]:
        """(chunk (H, 35) or None, error or None, latency [ms]); never raises."""
        t0 = time.perf_counter()
        try:
            out = self.source.predict_action_chunk(batch, noise=noise)
        except Exception as e:  # noqa: BLE001 - server gone / timeout / model error: hold, report, go on
            return None, f"{type(e).__name__}: {e}", (time.perf_counter() - t0) * 1e3
        chunk = np.asarray(out.detach().cpu().numpy() if hasattr(out, "detach") else out, dtype=np.float64)
        if chunk.ndim == 3 and chunk.shape[0] == 1:
            chunk = chunk[0]
        return chunk, None, (time.perf_counter() - t0) * 1e3

    def _accept(self, chunk: np.ndarray | None, error: str | None, latency_ms: float, t: float) -> None:
        """Hand a prediction made for the observation at ``t`` to the executor (or count its failure)."""
        self.latencies_ms.append(latency_ms)
        if chunk is None:
            self.errors.append(f"t={t:.2f}s: {error}")
            self.executor.skip(t, error or "no prediction")
        elif not self.executor.push(chunk, t):  # invalid: rejected and counted by the executor
            self.errors.append(self.executor.rejections[-1])

    def _warmup(self, env) -> float:
        """One untimed-by-the-episode prediction on a blank observation; returns its latency [ms]."""
        s = self.schema
        obs = {BATCH_IMAGES: np.zeros((len(s.cameras), 3, s.image_size, s.image_size), np.uint8),
               BATCH_STATE: np.zeros(s.state_dim, np.float32), BATCH_INSTRUCTION: env.spec.instruction}
        if self.history:
            obs[BATCH_STATE_HISTORY] = np.zeros((len(self.history), s.state_dim), np.float32)
        t0 = time.perf_counter()
        try:
            self.source.predict_action_chunk(obs, noise=np.zeros((1, s.chunk, s.action_dim), np.float32))
        except Exception as e:  # noqa: BLE001 - reported by the first real query if it persists
            self.errors.append(f"warm-up: {type(e).__name__}: {e}")
        return (time.perf_counter() - t0) * 1e3

    def _current_pose_action(self) -> np.ndarray:
        """Hold the robot where it is (before the first valid chunk): current reference targets."""
        env = self.env
        targets = env.loop.controller.current_targets()
        c = env.spec.compliance
        hands = env.grasp_state().astype(float)
        base = BaseCommand(height=float(np.clip(env.sim.pelvis_height(), 0.5, 0.8)))
        return ControlInput(targets, np.array([c.left, c.right], float), hands, base).to_action()

    @property
    def stats(self) -> dict[str, Any]:
        """Counts of this episode (comparable across runs)."""
        return {"queries": self.queries, "rejected": self.executor.rejected, "errors": self.errors[:20],
                "n_errors": len(self.errors), "n_action_steps": self.chunk_cfg.n_action_steps,
                "ensemble_k": self.chunk_cfg.ensemble_k,
                "compliance_override": list(self.cfg.compliance_override) if self.cfg.compliance_override else None}

    @property
    def latency(self) -> dict[str, float]:
        """Policy query latency of this episode [ms] (machine-dependent)."""
        if not self.latencies_ms:
            return {}
        a = np.asarray(self.latencies_ms)
        return {"p50": round(float(np.percentile(a, 50)), 3), "p95": round(float(np.percentile(a, 95)), 3),
                "max": round(float(a.max()), 3), "n": int(a.size),
                "warmup": None if self.warmup_ms is None else round(self.warmup_ms, 3)}


def open_source(checkpoint: str | None = None, server: str | None = None, device: str = "cpu",
                timeout_s: float = 2.0, auth: Any = None) -> tuple[Any, Schema, str]:
    """(chunk source, schema, name) for a checkpoint / ONNX file, or a server endpoint.

    server: ``tcp://host:port`` (chip_vla's ``chip-vla serve``) or ``gr00t://host:port``
    (Isaac-GR00T's inference service; its schema is chip_vla's default layout).
    auth: :class:`~chip_vla.runtime.serving.auth.AuthConfig` of the client (CURVE keys, or insecure);
    a server on another machine needs it.
    """
    if (checkpoint is None) == (server is None):
        raise RolloutError("give exactly one of a checkpoint (--checkpoint DIR|FILE.onnx) and a policy server "
                           "(--policy-server tcp://host:port)")
    if checkpoint is not None:
        import torch

        from chip_vla.model.onnx_policy import load_any_policy

        if device == "cpu":
            # one intra-op thread: the sim shares the cores, and torch's spinning worker threads on a busy
            # 2-core machine made a 60 ms chunk take 4.5 s (measured, load 4.7); onnxruntime uses 1 too
            torch.set_num_threads(1)
        policy = load_any_policy(checkpoint, device=device)
        return policy, Schema.from_policy(policy), f"checkpoint:{checkpoint}"
    if server.startswith("gr00t://"):
        from chip_vla.runtime.serving.gr00t_client import Gr00tChipPolicy, Gr00tClient

        host, _, port = server.removeprefix("gr00t://").partition(":")
        client = Gr00tChipPolicy(Gr00tClient(host or "localhost", int(port or 5555),
                                             timeout_ms=int(timeout_s * 1000), auth=auth))
        return client, Schema(), f"gr00t:{server}"
    from chip_vla.runtime.serving.policy_client import PolicyClient

    client = PolicyClient(server, timeout_s=timeout_s, auth=auth)
    try:
        schema = client.schema
    except Exception as e:  # noqa: BLE001 - name the endpoint in one clear error
        client.close()
        raise RolloutError(f"policy server {server}: no schema ({type(e).__name__}: {e}); is `chip-vla serve` "
                           f"running there?") from None
    client._schema = schema  # noqa: SLF001 - fetched once, reused for every reply check
    return client, schema, f"server:{server}"


def make_runner(checkpoint: str | None = None, server: str | None = None, config: RunnerConfig | None = None,
                device: str = "cpu", timeout_s: float = 2.0, auth: Any = None) -> PolicyRunner:
    source, schema, name = open_source(checkpoint, server, device, timeout_s, auth)
    cfg = config or RunnerConfig()
    if cfg.n_action_steps is not None and not 1 <= cfg.n_action_steps <= schema.chunk:
        raise RolloutError(f"n_action_steps {cfg.n_action_steps} must be in [1, chunk={schema.chunk}]")
    return PolicyRunner(source, schema, name, cfg)


__all__ = ["PolicyRunner", "RolloutError", "RunnerConfig", "check_schema", "make_runner", "open_source"]
