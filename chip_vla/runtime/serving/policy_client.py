"""Client of chip_vla's policy server: timeouts, reconnects, schema checks, and a chunk source that holds.

:class:`PolicyClient` is a drop-in for a local policy (``predict_action_chunk(obs) -> (1, H, 35)``
numpy). A request that gets no reply within ``timeout_s`` raises :class:`PolicyTimeoutError` and
the REQ socket is rebuilt (a REQ socket that lost its reply is stuck otherwise), so the next call
reconnects by itself when the server is back. A reply that breaks the schema is a
:class:`PolicySchemaError` naming the field; an error reply is a :class:`PolicyServerError`.

:class:`HoldingChunkSource` is what a rollout loop uses: on any failure it does not raise but
returns a chunk that **holds** the last executed action (or a given fallback before the first
chunk) and reports the failure, so the robot keeps its targets while the server is gone.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chip_vla.constants import CHUNK
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.serving import msgpack_codec
from chip_vla.runtime.serving.auth import AuthConfig
from chip_vla.runtime.serving.policy_protocol import PROTOCOL_VERSION, Schema, SchemaError, check_actions
from chip_vla.runtime.serving.zmq_req import ReqSocket


class PolicyClientError(ChipRuntimeError, RuntimeError):
    """Base of the client's errors."""


class PolicyTimeoutError(PolicyClientError):
    pass


class PolicyServerError(PolicyClientError):
    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"server error ({kind}): {message}")
        self.kind = kind


class PolicySchemaError(PolicyClientError):
    pass


class PolicyClient:
    """REQ client of a :class:`~chip_vla.runtime.serving.policy_server.PolicyServer` at ``endpoint`` (tcp://host:port)."""

    def __init__(self, endpoint: str, timeout_s: float = 2.0, schema: Schema | None = None,
                 auth: AuthConfig | None = None) -> None:
        """auth: CURVE client keys (``secret_key``, ``server_key``); needed for a non-loopback endpoint."""
        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._req = ReqSocket(endpoint, auth, what="policy client")
        self._schema = schema

    @property
    def reconnects(self) -> int:
        return self._req.reconnects

    def close(self) -> None:
        self._req.close()

    def call(self, endpoint: str, **fields: Any) -> dict[str, Any]:
        """Send one request and return the (validated envelope of the) reply."""
        req_id = next(self._ids)
        raw = self._req.request(msgpack_codec.pack({"v": PROTOCOL_VERSION, "id": req_id, "endpoint": endpoint,
                                                    **fields}), int(1000 * self.timeout_s))
        if raw is None:
            raise PolicyTimeoutError(f"no reply from the policy server at {self.endpoint} within "
                                     f"{self.timeout_s:.2f} s ({endpoint}); reconnecting")
        try:
            reply = msgpack_codec.unpack(raw)
        except msgpack_codec.CodecError as e:
            raise PolicySchemaError(f"reply from {self.endpoint} is not a protocol message: {e}") from None
        if not isinstance(reply, dict) or reply.get("v") != PROTOCOL_VERSION:
            got = reply.get("v") if isinstance(reply, dict) else type(reply).__name__
            raise PolicySchemaError(f"reply from {self.endpoint} has protocol version {got!r}, expected "
                                    f"{PROTOCOL_VERSION} (is this a chip_vla policy server?)")
        if reply.get("id") != req_id:
            raise PolicySchemaError(f"reply id {reply.get('id')!r} does not match request id {req_id}")
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise PolicyServerError(str(err.get("type", "?")), str(err.get("message", reply)))
        return reply

    def ping(self) -> bool:
        try:
            self.call("ping")
            return True
        except PolicyClientError:
            return False

    def info(self) -> Schema:
        try:
            self._schema = Schema.from_dict(self.call("info").get("schema"))
        except SchemaError as e:
            raise PolicySchemaError(str(e)) from None
        return self._schema

    @property
    def schema(self) -> Schema:
        return self._schema if self._schema is not None else self.info()

    def reset(self) -> None:
        self.call("reset")

    def predict(self, obs: dict[str, Any], noise: np.ndarray | None = None, seed: int | None = None) -> np.ndarray:
        """(H, 35) float32 physical action chunk for one observation."""
        fields: dict[str, Any] = {"obs": {k: (np.asarray(v) if not isinstance(v, str | int) else v)
                                          for k, v in obs.items()}}
        if noise is not None:
            fields["noise"] = np.asarray(noise, np.float32).reshape(self.schema.chunk, self.schema.action_dim)
        if seed is not None:
            fields["seed"] = int(seed)
        reply = self.call("predict", **fields)
        if "actions" not in reply:
            raise PolicySchemaError(f"predict reply from {self.endpoint} has no 'actions' (keys {sorted(reply)})")
        try:
            return check_actions(reply["actions"], self.schema)
        except SchemaError as e:
            raise PolicySchemaError(f"predict reply from {self.endpoint}: {e}") from None

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> np.ndarray:
        """Same contract as a local policy's, batch of one: (1, H, 35) numpy."""
        return self.predict(obs, noise=None if noise is None else np.asarray(noise))[None]


@dataclass
class ChunkResult:
    actions: np.ndarray  # (H, 35)
    fresh: bool  # True: predicted now; False: holding
    error: str | None = None


@dataclass
class HoldingChunkSource:
    """Chunks from a client; on failure a chunk holding the last executed action (and the reason)."""

    client: Any  # PolicyClient, Gr00tChipPolicy, ... (anything with predict(obs) -> (H, 35))
    fallback_action: np.ndarray | None = None  # held before the first chunk arrives (e.g. the hold pose)
    executed_steps: int = 8  # steps of each chunk the runner executes before asking again
    failures: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)  # (monotonic time, error) of each failure
    _last: np.ndarray | None = None

    def next(self, obs: dict[str, Any]) -> ChunkResult:
        try:
            chunk = np.asarray(self.client.predict(obs), np.float32)
        except Exception as e:  # the server is gone, slow, or broken: keep the robot where it is
            self.failures += 1
            msg = f"{type(e).__name__}: {e}"
            self.events.append((time.monotonic(), msg))
            return ChunkResult(self._hold(), False, msg)
        self._last = chunk
        return ChunkResult(chunk, True)

    def _hold(self) -> np.ndarray:
        if self._last is not None:
            a = self._last[min(self.executed_steps, len(self._last)) - 1]
            n = len(self._last)
        elif self.fallback_action is not None:
            a = np.asarray(self.fallback_action, np.float32)
            n = CHUNK
        else:
            raise PolicyClientError("the policy server failed before the first chunk and no fallback_action was "
                                    "given to hold")
        return np.repeat(a[None], n, axis=0)
