"""VR / external teleop stream: a ZMQ SUB (or PULL) socket of SONIC planner messages -> operator commands.

:class:`StreamInput` drains its socket without blocking the 20 Hz loop; each message is decoded and
validated by :mod:`chip_vla.teleop.sonic_message`. A malformed message is **dropped** with a clear
message (counted in :attr:`StreamInput.errors`, the text in :attr:`StreamInput.last_error`) and the
last valid message is held. After ``timeout_s`` with no valid message the stream is stale: the
session then zeroes the base velocities (targets hold), as SONIC falls back to idle.

:func:`message_to_command` maps a message onto what the action carries:

* targets: ``vr_position`` / ``vr_orientation`` (SONIC order left wrist, right wrist, head; root
  frame) re-ordered to chip_vla's head, left wrist, right wrist; without ``vr_orientation`` the
  current target orientations are kept;
* compliance: 1/k = ``compliance_scale`` x ``vr_compliance[:2]`` (SONIC's units are 1/k x 10; the
  head entry has no counterpart in the CHIP controller and is ignored);
* base: walking modes give (vx, vy) = speed x the movement direction rotated into the root frame;
  the yaw rate turns the pelvis toward ``facing`` (``yaw_gain`` x heading error, clamped); squat
  mode sets the height (``squat_height_m`` when the message gives none) and stands still.

Authentication (:mod:`chip_vla.runtime.serving.auth`): a robot never executes a stream it has not
authenticated. On a loopback endpoint no keys are needed; on any other interface the receiver
is the CURVE server (``StreamConfig.auth``: ``secret_key`` + ``authorized_keys`` of the senders)
— a sender with another key completes no handshake, so none of its messages arrive, and it is
logged — or ``auth.insecure`` is set explicitly (an existing VR app without CURVE), which warns
on every connection.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from chip_vla.rotations import quat_to_matrix
from chip_vla.runtime.control.types import BaseCommand, ThreePoint
from chip_vla.runtime.serving.auth import AuthConfig, SocketGuard
from chip_vla.teleop.errors import MessageError
from chip_vla.teleop.operator import StreamCommand
from chip_vla.teleop.sonic_message import TOPIC, PlannerMessage, decode, heading

log = logging.getLogger(__name__)

_SONIC_TO_CHIP = (2, 0, 1)  # chip point i (head, left, right) <- SONIC point _SONIC_TO_CHIP[i]


@dataclass(frozen=True)
class StreamConfig:
    """Where the stream comes from and how its messages map to commands."""

    # --- socket
    endpoint: str = "tcp://127.0.0.1:5556"  # ZMQ endpoint
    socket: str = "sub"  # "sub" (SONIC's planner topic) or "pull"
    bind: bool | None = None  # None: SUB connects to the sender, PULL binds
    topic: str = TOPIC  # SUB topic filter; also stripped from message starts
    auth: AuthConfig = field(default_factory=AuthConfig)  # CURVE keys (receiver = CURVE server) or insecure
    # --- liveness
    timeout_s: float = 0.5  # no valid message for this long -> stale (base velocities zeroed) [s]
    # --- mapping
    compliance_scale: float = 0.1  # 1/k [m/N] per vr_compliance unit (SONIC: observation = 1/k x 10)
    yaw_gain: float = 1.5  # yaw rate per radian of facing error [1/s]
    mode_speeds_mps: tuple[float, float, float, float, float] = (0.0, 0.2, 0.4, 0.6, 0.0)  # default speed per mode
    stand_height_m: float = 0.74  # pelvis height when the message gives none (non-squat modes) [m]
    squat_height_m: float = 0.55  # squat height when the message gives none [m]

    def __post_init__(self) -> None:
        if self.socket not in ("sub", "pull"):
            raise ValueError(f"StreamConfig.socket must be 'sub' or 'pull', got {self.socket!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"StreamConfig.timeout_s must be > 0 s, got {self.timeout_s}")
        if not 0 < self.compliance_scale <= 1:
            raise ValueError(f"StreamConfig.compliance_scale must be in (0, 1], got {self.compliance_scale}")
        if len(self.mode_speeds_mps) != 5:
            raise ValueError(f"StreamConfig.mode_speeds_mps needs 5 speeds (modes 0-4), got {self.mode_speeds_mps}")

    @property
    def binds(self) -> bool:
        return self.socket == "pull" if self.bind is None else bool(self.bind)


class StreamInput:
    """The receiving end (see module doc). ``clock`` gives the time used for staleness [s]."""

    def __init__(self, config: StreamConfig | None = None, clock: Callable[[], float] = time.monotonic,
                 context=None) -> None:
        import zmq

        self.config = cfg = config or StreamConfig()
        self.clock = clock
        # a CURVE server runs its own ZAP handler, which needs a context of its own
        self._own_ctx = cfg.auth.curve and context is None
        self._ctx = context or (zmq.Context() if self._own_ctx else zmq.Context.instance())
        self._sock = self._ctx.socket(zmq.SUB if cfg.socket == "sub" else zmq.PULL)
        self._sock.setsockopt(zmq.LINGER, 0)
        if cfg.socket == "sub":
            self._sock.setsockopt(zmq.SUBSCRIBE, cfg.topic.encode())
        try:
            self._guard = SocketGuard(self._sock, cfg.endpoint, cfg.auth, curve_server=True, what="teleop stream")
        except BaseException:
            self._sock.close()
            raise
        try:
            (self._sock.bind if cfg.binds else self._sock.connect)(cfg.endpoint)
        except zmq.ZMQError as e:
            self._guard.close()
            self._sock.close()
            raise ValueError(f"StreamConfig.endpoint {cfg.endpoint!r}: cannot {'bind' if cfg.binds else 'connect'} "
                             f"({e}); expected e.g. tcp://127.0.0.1:5556 or ipc:///tmp/teleop") from None
        self.last: PlannerMessage | None = None
        self.last_time: float | None = None
        self.received = 0  # messages received (valid or not)
        self.valid = 0
        self.errors = 0
        self.last_error: str | None = None

    def poll(self, timeout_s: float = 0.0) -> int:
        """Drain the socket (waiting at most ``timeout_s`` for the first message); returns valid messages."""
        import zmq

        n_valid = 0
        wait_ms = int(max(0.0, timeout_s) * 1000)
        self._guard.check()
        while self._sock.poll(wait_ms, zmq.POLLIN):
            data = self._sock.recv(zmq.NOBLOCK)
            wait_ms = 0
            self.received += 1
            try:
                msg = decode(data, self.config.topic)
            except MessageError as e:
                self.errors += 1
                self.last_error = str(e)
                log.warning("%s", e)
                continue
            self.last, self.last_time = msg, self.clock()
            self.valid += 1
            n_valid += 1
        return n_valid

    @property
    def fresh(self) -> bool:
        """A valid message arrived within ``timeout_s``."""
        return self.last_time is not None and self.clock() - self.last_time <= self.config.timeout_s

    def close(self) -> None:
        self._guard.close()
        self._sock.close()
        if self._own_ctx:
            self._ctx.term()

    def __enter__(self) -> StreamInput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def message_to_command(msg: PlannerMessage, root_yaw_w: float, current: ThreePoint,
                       config: StreamConfig | None = None) -> StreamCommand:
    """The operator command of one message (see module doc); ``root_yaw_w`` is the pelvis yaw in the world [rad]."""
    cfg = config or StreamConfig()
    targets = None
    if msg.vr_position is not None:
        p = msg.vr_position.reshape(3, 3)
        pos = p[list(_SONIC_TO_CHIP)]
        if msg.vr_orientation is not None:
            rot = quat_to_matrix(msg.vr_orientation.reshape(3, 4)[list(_SONIC_TO_CHIP)])
        else:
            rot = current.rot.copy()
        targets = ThreePoint(pos=pos.copy(), rot=rot)
    comp = None if msg.vr_compliance is None else cfg.compliance_scale * msg.vr_compliance[:2]
    # base
    vx = vy = 0.0
    if msg.mode in (1, 2, 3):
        d = np.asarray(msg.movement[:2], float)
        n = float(np.linalg.norm(d))
        if n > 1e-5:
            speed = msg.speed if msg.speed > 0 else cfg.mode_speeds_mps[msg.mode]
            c, s = math.cos(root_yaw_w), math.sin(root_yaw_w)
            d_root = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) / n  # R_z(-yaw) @ d
            vx, vy = (float(v) for v in speed * d_root)
    want = heading(msg.facing)
    yaw_rate = 0.0 if want is None else cfg.yaw_gain * _wrap(want - root_yaw_w)
    if msg.mode == 4:
        height = msg.height if msg.height >= 0 else cfg.squat_height_m
    else:
        height = msg.height if msg.height >= 0 else cfg.stand_height_m
    return StreamCommand(targets=targets, compliance=comp, base=BaseCommand(vx, vy, float(yaw_rate), float(height)))
