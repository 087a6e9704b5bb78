"""Serve a chip_vla policy over ZMQ (protocol: :mod:`chip_vla.runtime.serving.policy_protocol`).

The server takes **any** object with ``predict_action_chunk(obs) -> (B, H, 35) | (H, 35)`` (torch
tensor or numpy array): a :class:`~chip_vla.model.modeling_chip_vla.ChipVLAPolicy` loaded from a
checkpoint, an :class:`~chip_vla.model.onnx_policy.OnnxPolicy`, or a stub in tests. Every request is
validated against the policy's :class:`~chip_vla.runtime.serving.policy_protocol.Schema` and answered; a
malformed request or a failing policy gets an error reply, never a dead server. One request at a
time (REP); the loop polls so :meth:`PolicyServer.stop` ends it within ``poll_ms``.

It binds ``tcp://127.0.0.1:5555`` by default; on any other interface it needs CURVE keys or an
explicit ``insecure`` (:mod:`chip_vla.runtime.serving.auth`): a client whose key is not in
``authorized_keys`` completes no handshake, gets no reply, and is logged.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla.runtime.serving import msgpack_codec
from chip_vla.runtime.serving.auth import AuthConfig, SocketGuard
from chip_vla.runtime.serving.policy_protocol import (
    ENDPOINTS,
    PROTOCOL_VERSION,
    Schema,
    SchemaError,
    check_actions,
    check_observation,
    error_reply,
)

log = logging.getLogger(__name__)

DEFAULT_BIND = "tcp://127.0.0.1:5555"  # this machine only; another interface needs CURVE keys or --insecure


class PolicyServer:
    """ZMQ REP server around a policy object."""

    def __init__(self, policy: Any, bind: str = DEFAULT_BIND, schema: Schema | None = None,
                 name: str = "", poll_ms: int = 100, auth: AuthConfig | None = None) -> None:
        import zmq

        self.policy = policy
        self.schema = schema or Schema.from_policy(policy)
        self.name = name or type(policy).__name__
        self.poll_ms = poll_ms
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.REP)
        self.sock.setsockopt(zmq.LINGER, 0)
        try:
            self.guard = SocketGuard(self.sock, bind, auth, curve_server=True, what="policy server")
        except BaseException:
            self.sock.close(0)
            self.ctx.term()
            raise
        self.sock.bind(bind)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self._stop = threading.Event()
        self.requests = 0
        self.errors = 0

    # ------------------------------------------------------------------ one request
    def handle(self, data: bytes) -> bytes:
        """Answer one request (bytes in, bytes out); never raises."""
        req_id = None
        try:
            req = msgpack_codec.unpack(data)
            if not isinstance(req, dict):
                raise SchemaError(f"request is a {type(req).__name__}, expected a map")
            req_id = req.get("id")
            if req.get("v") != PROTOCOL_VERSION:
                raise SchemaError(f"field 'v' is {req.get('v')!r}, this server speaks protocol {PROTOCOL_VERSION}")
            endpoint = req.get("endpoint")
            if endpoint not in ENDPOINTS:
                raise SchemaError(f"field 'endpoint' is {endpoint!r}; endpoints are: {', '.join(ENDPOINTS)}")
            reply = getattr(self, f"_ep_{endpoint}")(req)
            reply.update(v=PROTOCOL_VERSION, id=req_id, ok=True)
        except (SchemaError, msgpack_codec.CodecError) as e:
            self.errors += 1
            reply = error_reply(req_id, "SchemaError", str(e))
        except Exception as e:  # the policy failed on a valid request (unknown instruction, ...)
            self.errors += 1
            log.exception("policy failed")
            reply = error_reply(req_id, "PolicyError", f"{type(e).__name__}: {e}")
        self.requests += 1
        return msgpack_codec.pack(reply)

    def _ep_ping(self, req: dict) -> dict:
        return {"message": "ok"}

    def _ep_info(self, req: dict) -> dict:
        return {"schema": self.schema.to_dict(), "policy": self.name}

    def _ep_reset(self, req: dict) -> dict:
        if hasattr(self.policy, "reset"):
            self.policy.reset()
        return {}

    def _ep_predict(self, req: dict) -> dict:
        t0 = time.perf_counter()
        obs = check_observation(req.get("obs"), self.schema)
        H, A = self.schema.chunk, self.schema.action_dim
        noise = req.get("noise")
        if noise is not None:
            noise = check_actions(noise, self.schema).reshape(1, H, A)
        elif req.get("seed") is not None:
            if not isinstance(req["seed"], int):
                raise SchemaError(f"field 'seed' is a {type(req['seed']).__name__}, expected int")
            noise = np.random.default_rng(req["seed"]).standard_normal((1, H, A)).astype(np.float32)
        out = self.policy.predict_action_chunk(obs, noise=noise) if noise is not None \
            else self.policy.predict_action_chunk(obs)
        out = np.asarray(out.detach().cpu().numpy() if hasattr(out, "detach") else out, dtype=np.float32)
        if out.ndim == 3:
            out = out[0]
        try:
            actions = check_actions(out, self.schema)
        except SchemaError as e:
            raise RuntimeError(f"the policy returned a bad chunk: {e}") from None
        return {"actions": actions, "server_ms": 1e3 * (time.perf_counter() - t0)}

    # ------------------------------------------------------------------ loop
    def serve_forever(self) -> None:
        import zmq

        log.info("policy server %s listening on %s", self.name, self.endpoint)
        while not self._stop.is_set():
            ready = self.sock.poll(self.poll_ms, zmq.POLLIN)
            self.guard.check()
            if not ready:
                continue
            self.sock.send(self.handle(self.sock.recv()))
        self.guard.close()
        self.sock.close(0)
        self.ctx.term()

    def start(self) -> PolicyServer:
        """Serve in a daemon thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="policy-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        t = getattr(self, "_thread", None)
        if t is not None:
            t.join(timeout=5.0)


def serve_checkpoint(checkpoint: str | Path, bind: str = DEFAULT_BIND, device: str = "cpu",
                     auth: AuthConfig | None = None) -> PolicyServer:
    """A server for a chip_vla checkpoint / run directory (or a ``.onnx`` export)."""
    from chip_vla.model.onnx_policy import load_any_policy

    if auth is None or not auth.curve:  # refuse a bad bind before loading the policy
        SocketGuard.check_endpoint(bind, auth, "policy server")
    policy = load_any_policy(checkpoint, device=device)
    return PolicyServer(policy, bind, name=f"{type(policy).__name__}({checkpoint})", auth=auth)


class StubPolicy:
    """A stand-in policy for transport tests and benches: the chunk is a known function of the observation.

    ``actions[t, i] = state[i % state_dim] + 0.01 t + mean(images) / 255`` (+ noise[t, i] when given).
    """

    def __init__(self, schema: Schema | None = None) -> None:
        self.schema = schema or Schema()
        self.calls = 0

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> np.ndarray:
        self.calls += 1
        s = self.schema
        state = np.asarray(obs["state"], np.float32).reshape(-1)
        t = np.arange(s.chunk, dtype=np.float32)[:, None]
        idx = np.arange(s.action_dim) % s.state_dim
        out = state[idx][None] + 0.01 * t + float(np.asarray(obs["images"]).mean()) / 255.0
        if noise is not None:
            out = out + np.asarray(noise, np.float32).reshape(s.chunk, s.action_dim)
        return out[None].astype(np.float32)
