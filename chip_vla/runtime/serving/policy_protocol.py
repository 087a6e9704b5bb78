"""chip_vla's policy-server protocol (v1): ZMQ REQ/REP, msgpack bodies with numpy arrays (:mod:`msgpack_codec`).

Request::

    {"v": 1, "id": <int>, "endpoint": "predict" | "info" | "ping" | "reset",
     "obs": {"images": uint8 (n_cam, 3, S, S), "state": float32 (58,), "instruction": str,
             "embodiment_id": int (optional)},          # predict only
     "noise": float32 (H, 35) (optional), "seed": int (optional)}

``noise`` is the t = 0 sample of the flow (exact comparisons); ``seed`` draws it on the server as
``numpy.random.default_rng(seed).standard_normal((H, 35))``; neither: the server's torch RNG.

Response::

    {"v": 1, "id": <same>, "ok": true, "actions": float32 (H, 35), "server_ms": float}
    {"v": 1, "id": <same>, "ok": false, "error": {"type": "SchemaError" | "PolicyError" | ..., "message": str}}

``info`` returns ``{"ok": true, "schema": {...}}`` with the :class:`Schema` fields.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from chip_vla import layout
from chip_vla.constants import (
    BATCH_EMBODIMENT,
    BATCH_IMAGES,
    BATCH_INSTRUCTION,
    BATCH_STATE,
    CAMERA_NAMES,
    CHUNK,
)
from chip_vla.runtime.errors import ChipRuntimeError

PROTOCOL_VERSION = 1
ENDPOINTS = ("predict", "info", "ping", "reset")


class SchemaError(ChipRuntimeError, ValueError):
    """A message that does not follow the protocol; the message names the field, expected and got."""


@dataclass(frozen=True)
class Schema:
    """What a served policy takes and returns."""

    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: int = 96
    state_dim: int = layout.STATE_DIM
    action_dim: int = layout.ACTION_DIM
    chunk: int = CHUNK
    instructions: tuple[str, ...] = field(default_factory=tuple)  # known ones (informative)

    @classmethod
    def from_policy(cls, policy: Any) -> Schema:
        """From a chip_vla policy's ``config`` (ChipVLAConfig); defaults for objects without one."""
        cfg = getattr(policy, "config", None)
        if cfg is None:
            return cls()
        return cls(tuple(cfg.cameras), int(cfg.image_size), int(cfg.state_dim), int(cfg.action_dim),
                   int(cfg.chunk_size), tuple(getattr(cfg, "instructions", ()) or ()))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"], d["instructions"] = list(self.cameras), list(self.instructions)
        return d

    @classmethod
    def from_dict(cls, d: Any) -> Schema:
        try:
            return cls(tuple(d["cameras"]), int(d["image_size"]), int(d["state_dim"]), int(d["action_dim"]),
                       int(d["chunk"]), tuple(d.get("instructions", ())))
        except (KeyError, TypeError, ValueError) as e:
            raise SchemaError(f"info response has a malformed schema ({e}); expected keys cameras, image_size, "
                              "state_dim, action_dim, chunk") from None


def _array(value: Any, name: str, shape: tuple[int, ...], dtypes: tuple[str, ...]) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise SchemaError(f"field {name!r} is a {type(value).__name__}, expected an array of shape {shape}")
    if value.shape != shape:
        raise SchemaError(f"field {name!r} has shape {value.shape}, expected {shape}")
    if value.dtype.kind not in dtypes:
        raise SchemaError(f"field {name!r} has dtype {value.dtype}, expected {'/'.join(dtypes)}")
    if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
        raise SchemaError(f"field {name!r} contains NaN/inf")
    return value


def check_observation(obs: Any, schema: Schema) -> dict[str, Any]:
    """Validate a predict request's ``obs`` against the schema; returns the policy's observation dict."""
    if not isinstance(obs, dict):
        raise SchemaError(f"field 'obs' is a {type(obs).__name__}, expected a map with images, state, instruction")
    missing = [k for k in (BATCH_IMAGES, BATCH_STATE, BATCH_INSTRUCTION) if k not in obs]
    if missing:
        raise SchemaError(f"field 'obs' is missing {missing}; expected keys: images, state, instruction "
                          "(+ embodiment_id)")
    unknown = sorted(set(obs) - {BATCH_IMAGES, BATCH_STATE, BATCH_INSTRUCTION, BATCH_EMBODIMENT})
    if unknown:
        raise SchemaError(f"field 'obs' has unknown keys {unknown}; expected images, state, instruction, embodiment_id")
    n, s = len(schema.cameras), schema.image_size
    images = _array(obs[BATCH_IMAGES], "obs.images", (n, 3, s, s), ("u",))
    if images.dtype != np.uint8:
        raise SchemaError(f"field 'obs.images' has dtype {images.dtype}, expected uint8")
    state = _array(obs[BATCH_STATE], "obs.state", (schema.state_dim,), ("f",))
    instr = obs[BATCH_INSTRUCTION]
    if not isinstance(instr, str):
        raise SchemaError(f"field 'obs.instruction' is a {type(instr).__name__}, expected a string")
    out = {BATCH_IMAGES: images, BATCH_STATE: state.astype(np.float32), BATCH_INSTRUCTION: instr}
    if BATCH_EMBODIMENT in obs:
        if not isinstance(obs[BATCH_EMBODIMENT], int):
            raise SchemaError(f"field 'obs.embodiment_id' is a {type(obs[BATCH_EMBODIMENT]).__name__}, expected int")
        out[BATCH_EMBODIMENT] = obs[BATCH_EMBODIMENT]
    return out


def check_actions(actions: Any, schema: Schema) -> np.ndarray:
    return _array(actions, "actions", (schema.chunk, schema.action_dim), ("f",)).astype(np.float32)


def error_reply(req_id: Any, kind: str, message: str) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "id": req_id, "ok": False, "error": {"type": kind, "message": message}}
