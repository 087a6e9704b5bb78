"""Client for Isaac-GR00T's inference service (N1.5), so a real GR00T fine-tuned on a chip_vla export drives the runner.

Wire protocol (Isaac-GR00T ``gr00t/eval/service.py``, ``gr00t/eval/robot.py``): ZMQ REQ/REP; each
message is msgpack, numpy arrays as ``{"__ndarray_class__": True, "as_npy": <np.save bytes>}``
(loaded here with ``allow_pickle=False``). A request is ``{"endpoint": name, "data": {...}}``
(+ ``"api_token"``); endpoints ``ping``, ``kill``, ``get_modality_config``, ``get_action``; a
failure comes back as ``{"error": str}``. Older Isaac-GR00T commits serialised with ``torch.save``
(pickle); that variant is not supported (unpickling a server's reply can run code).

Key mapping (:class:`Gr00tChipPolicy`), from the ``meta/modality.json`` that ``chip-vla export``
writes (:func:`chip_vla.data.modality.chip_modality`): ``video.left`` / ``video.right`` (1, H, W, 3)
uint8; ``state.<field>`` (1, d) float32 for every state field (``joints``, ``head_pos``, ...);
``annotation.human.action.task_description``: [instruction]. The reply's ``action.<field>`` (H, d)
arrays are put back into the 35-float layout; rot6d blocks are re-orthonormalised (Gram-Schmidt on
the two rows), compliance clamped to [0, 0.05] m/N and closure to [0, 1] (GR00T's head does not
post-process as chip_vla's does). Missing keys or wrong widths are a :class:`Gr00tSchemaError`
listing what was expected.
"""

from __future__ import annotations

import io
import json
from typing import Any

import msgpack
import numpy as np

from chip_vla import layout
from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE, CAMERA_NAMES, CHUNK
from chip_vla.rotations import matrix_to_rot6d, rot6d_to_matrix
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.serving.auth import AuthConfig
from chip_vla.runtime.serving.zmq_req import ReqSocket

TASK_KEY = "annotation.human.action.task_description"


class Gr00tError(ChipRuntimeError, RuntimeError):
    pass


class Gr00tTimeoutError(Gr00tError):
    pass


class Gr00tServerError(Gr00tError):
    pass


class Gr00tSchemaError(Gr00tError):
    pass


# ----------------------------------------------------------------------------- wire format
def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "O":
            raise Gr00tSchemaError("object arrays cannot be sent to GR00T (allow_pickle=False on both sides)")
        buf = io.BytesIO()
        np.save(buf, obj, allow_pickle=False)
        return {"__ndarray_class__": True, "as_npy": buf.getvalue()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot serialise a {type(obj).__name__} for GR00T")


def _load_npy(data: bytes) -> np.ndarray:
    """``np.load(allow_pickle=False)`` after checking the header's size against the bytes sent.

    np.load allocates the header's shape before reading: a 100-byte reply declaring (10**12,) floats
    would try to allocate 8 TB. The declared size must fit in what arrived.
    """
    fmt = np.lib.format
    buf = io.BytesIO(data)
    version = fmt.read_magic(buf)
    read = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(version)
    if read is None:
        raise Gr00tSchemaError(f"npy version {version} is not supported (1.0 or 2.0)")
    shape, _, dtype = read(buf)
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if need > len(data) - buf.tell():
        raise Gr00tSchemaError(f"npy array declares shape {shape} ({need} bytes) but {len(data) - buf.tell()} "
                               "bytes arrived")
    return np.load(io.BytesIO(data), allow_pickle=False)


def _decode(obj: dict) -> Any:
    if "__ndarray_class__" in obj:
        return _load_npy(obj["as_npy"])
    if "__ModalityConfig_class__" in obj:  # pydantic ModalityConfig -> its fields as a dict
        return json.loads(obj["as_json"])
    return obj


def to_bytes(data: Any) -> bytes:
    return msgpack.packb(data, default=_encode)


def from_bytes(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, object_hook=_decode)
    except Exception as e:
        raise Gr00tSchemaError(f"reply is not an Isaac-GR00T message ({type(e).__name__}: {e})") from None


# ----------------------------------------------------------------------------- client
class Gr00tClient:
    """Isaac-GR00T ``ExternalRobotInferenceClient`` equivalent, with a receive timeout and reconnects."""

    def __init__(self, host: str = "localhost", port: int = 5555, timeout_ms: int = 15000,
                 api_token: str | None = None, auth: AuthConfig | None = None) -> None:
        """auth: Isaac-GR00T's server has no CURVE, so a server on another machine needs ``AuthConfig(insecure=True)``."""
        self.host, self.port, self.timeout_ms, self.api_token = host, port, timeout_ms, api_token
        self._req = ReqSocket(f"tcp://{host}:{port}", auth, what="GR00T client")

    @property
    def reconnects(self) -> int:
        return self._req.reconnects

    def close(self) -> None:
        self._req.close()

    def call_endpoint(self, endpoint: str, data: dict | None = None, requires_input: bool = True) -> Any:
        request: dict[str, Any] = {"endpoint": endpoint}
        if requires_input:
            request["data"] = data
        if self.api_token:
            request["api_token"] = self.api_token
        raw = self._req.request(to_bytes(request), self.timeout_ms)
        if raw is None:
            raise Gr00tTimeoutError(f"no reply from the GR00T server at tcp://{self.host}:{self.port} within "
                                    f"{self.timeout_ms} ms ({endpoint}); reconnecting")
        response = from_bytes(raw)
        if isinstance(response, dict) and "error" in response:
            raise Gr00tServerError(f"GR00T server error: {response['error']}")
        return response

    def ping(self) -> bool:
        try:
            self.call_endpoint("ping", requires_input=False)
            return True
        except Gr00tError:
            return False

    def get_modality_config(self) -> dict[str, Any]:
        return self.call_endpoint("get_modality_config", requires_input=False)

    def get_action(self, observations: dict[str, Any]) -> dict[str, Any]:
        return self.call_endpoint("get_action", observations)

    def kill_server(self) -> None:
        self.call_endpoint("kill", requires_input=False)


# ----------------------------------------------------------------------------- chip_vla <-> GR00T keys
def _key(name: str) -> str:
    return name.replace(".", "_")


STATE_KEYS: tuple[tuple[str, slice], ...] = tuple((f"state.{_key(f.name)}", f.slice) for f in layout.STATE_FIELDS)
ACTION_KEYS: tuple[tuple[str, slice], ...] = tuple((f"action.{_key(f.name)}", f.slice) for f in layout.ACTION_FIELDS)
VIDEO_KEYS: tuple[str, ...] = tuple(f"video.{c}" for c in CAMERA_NAMES)


def chip_to_gr00t_obs(obs: dict[str, Any]) -> dict[str, Any]:
    """A chip_vla observation (images (2, 3, H, W) uint8, state (58,), instruction) as GR00T's keys."""
    images = np.asarray(obs[BATCH_IMAGES])
    state = np.asarray(obs[BATCH_STATE], np.float32).reshape(-1)
    if images.ndim != 4 or images.shape[0] != len(VIDEO_KEYS) or images.shape[1] != 3 or images.dtype != np.uint8:
        raise Gr00tSchemaError(f"images have shape {images.shape} dtype {images.dtype}; expected "
                               f"({len(VIDEO_KEYS)}, 3, H, W) uint8 for {', '.join(VIDEO_KEYS)}")
    if state.shape != (layout.STATE_DIM,):
        raise Gr00tSchemaError(f"state has shape {state.shape}, expected ({layout.STATE_DIM},)")
    out: dict[str, Any] = {k: np.ascontiguousarray(images[i].transpose(1, 2, 0))[None]  # (1, H, W, 3)
                           for i, k in enumerate(VIDEO_KEYS)}
    for k, s in STATE_KEYS:
        out[k] = state[s][None].copy()  # (1, d)
    out[TASK_KEY] = [str(obs[BATCH_INSTRUCTION])]
    return out


def gr00t_to_chip_actions(action: Any, horizon: int = CHUNK) -> np.ndarray:
    """GR00T's ``action.*`` dict -> (horizon, 35), post-processed (Gram-Schmidt rot6d, clamps)."""
    if not isinstance(action, dict):
        raise Gr00tSchemaError(f"get_action returned a {type(action).__name__}, expected a dict of action.* arrays")
    expected = [k for k, _ in ACTION_KEYS]
    missing = [k for k in expected if k not in action]
    if missing:
        got = sorted(k for k in action if isinstance(k, str))
        raise Gr00tSchemaError(f"GR00T reply lacks {missing}; got keys {got}; expected {expected} "
                               "(the action keys of the chip_vla export's meta/modality.json)")
    out = np.zeros((horizon, layout.ACTION_DIM), np.float32)
    for k, s in ACTION_KEYS:
        try:
            a = np.asarray(action[k], np.float32)
        except (TypeError, ValueError, OverflowError):
            raise Gr00tSchemaError(f"GR00T reply field {k!r} is a {type(action[k]).__name__}, expected a numeric "
                                   f"array of shape ({horizon}, {s.stop - s.start})") from None
        if a.ndim == 3 and a.shape[0] == 1:  # a batch of one
            a = a[0]
        width = s.stop - s.start
        if a.ndim == 1 and width == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[1] != width or a.shape[0] < horizon:
            raise Gr00tSchemaError(f"GR00T reply field {k!r} has shape {a.shape}, expected (>= {horizon}, {width})")
        if not np.all(np.isfinite(a)):
            raise Gr00tSchemaError(f"GR00T reply field {k!r} contains NaN/inf")
        out[:, s] = a[:horizon]
    for f in layout.ACTION_FIELDS:
        if f.name.endswith(".rot6d"):
            out[:, f.slice] = matrix_to_rot6d(rot6d_to_matrix(out[:, f.slice], strict=False))
    out[:, layout.ACTION_COMPLIANCE] = np.clip(out[:, layout.ACTION_COMPLIANCE], layout.COMPLIANCE_MIN,
                                               layout.COMPLIANCE_MAX)
    out[:, layout.ACTION_HANDS] = np.clip(out[:, layout.ACTION_HANDS], 0.0, 1.0)
    return out


class Gr00tChipPolicy:
    """A GR00T inference service seen as a chip_vla policy: ``predict(obs) -> (H, 35)``."""

    def __init__(self, client: Gr00tClient, horizon: int = CHUNK) -> None:
        self.client = client
        self.horizon = horizon

    def predict(self, obs: dict[str, Any]) -> np.ndarray:
        return gr00t_to_chip_actions(self.client.get_action(chip_to_gr00t_obs(obs)), self.horizon)

    def predict_action_chunk(self, obs: dict[str, Any], noise: Any = None) -> np.ndarray:
        return self.predict(obs)[None]
