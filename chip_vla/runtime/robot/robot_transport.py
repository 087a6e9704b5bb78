"""Transports of the robot backend: DDS (rt/lowcmd, rt/lowstate, odometry), in-memory (tests), dry run (prints).

A transport moves encoded samples (:mod:`chip_vla.runtime.robot.dds_messages`): ``write_cmd(bytes)``,
``poll_state() -> [bytes]``, ``poll_odom() -> [bytes]``.
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Protocol, TextIO

import numpy as np

from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.robot import dds_messages as dm


class TransportError(ChipRuntimeError, RuntimeError):
    """A transport used for what it cannot do (e.g. writing through a read-only one)."""


class LowLevelTransport(Protocol):
    def write_cmd(self, data: bytes) -> None: ...

    def poll_state(self) -> list[bytes]: ...

    def poll_odom(self) -> list[bytes]: ...


class DdsTransport:
    """``rt/lowcmd`` writer + ``rt/lowstate`` (+ odometry) readers on one DDS domain."""

    def __init__(self, cfg, publish: bool = True) -> None:
        """``cfg``: a :class:`~chip_vla.runtime.robot.robot_dds.RobotConfig` (domain, interface, topic names)."""
        from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_
        from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_

        from chip_vla.runtime.robot.dds_io import DdsDomain

        self.dds = DdsDomain(cfg.domain_id, cfg.interface)
        self._cmd = self.dds.writer(cfg.lowcmd_topic, LowCmd_) if publish else None
        self._state = self.dds.reader(cfg.lowstate_topic, LowState_, depth=16)
        self._odom = self.dds.reader(cfg.odom_topic, SportModeState_) if cfg.odom_topic else None

    def write_cmd(self, data: bytes) -> None:
        if self._cmd is None:
            raise TransportError("this DDS transport is read-only (dry run)")
        self._cmd.write(data)

    def poll_state(self) -> list[bytes]:
        return self._state.take()

    def poll_odom(self) -> list[bytes]:
        return self._odom.take() if self._odom is not None else []


class MemoryTransport:
    """In-process transport for tests and dry runs: states are pushed in, commands collected."""

    def __init__(self, keep: int = 1000) -> None:
        self.states: list[bytes] = []
        self.odom: list[bytes] = []
        self.written: deque[bytes] = deque(maxlen=keep)

    def push_state(self, data: bytes) -> None:
        self.states.append(data)

    def write_cmd(self, data: bytes) -> None:
        self.written.append(data)

    def poll_state(self) -> list[bytes]:
        out, self.states = self.states, []
        return out

    def poll_odom(self) -> list[bytes]:
        out, self.odom = self.odom, []
        return out


class DryRunTransport:
    """Prints what would be published (every ``print_every``-th command); reads state from ``inner``."""

    def __init__(self, inner: LowLevelTransport | None, print_every: int = 50, out: TextIO | None = None) -> None:
        self.inner = inner
        self.print_every = print_every
        self.out = out or sys.stdout
        self.count = 0

    def write_cmd(self, data: bytes) -> None:
        self.count += 1
        if (self.count - 1) % self.print_every:
            return
        rec = dm.lowcmd_from_wire(data)
        m = rec["motor_cmd"][: dm.NUM_BODY_MOTORS]
        print(f"[dry-run] lowcmd #{self.count} crc={int(rec['crc']):#010x} mode_machine={int(rec['mode_machine'])} "
              f"enabled={int(np.count_nonzero(m['mode']))} kp=[{m['kp'].min():.1f},{m['kp'].max():.1f}] "
              f"kd=[{m['kd'].min():.2f},{m['kd'].max():.2f}] |tau_ff|max={np.abs(m['tau']).max():.2f} "
              f"q[0:3]={np.round(m['q'][:3], 3).tolist()}", file=self.out, flush=True)

    def poll_state(self) -> list[bytes]:
        return self.inner.poll_state() if self.inner is not None else []

    def poll_odom(self) -> list[bytes]:
        return self.inner.poll_odom() if self.inner is not None else []
