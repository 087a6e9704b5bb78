"""Raw-bytes DDS endpoints on one cyclonedds domain, bound to one network interface (``lo`` for the loopback robot).

Topics are created with ``unitree_sdk2py``'s IDL classes, so discovery and type matching are
exactly those of Unitree's SDK (and of the real robot); samples are written and taken as bytes
(:mod:`chip_vla.runtime.robot.dds_messages` encodes them) through cyclonedds' C layer, because the
pure-Python IDL serializer costs ~1 ms per ``LowCmd_`` and ~2 ms per ``LowState_`` decode on this
machine. QoS are cyclonedds' defaults, as in ``unitree_sdk2py.core.channel`` (reader keep-last 1
unless ``depth`` is given).

Unlike ``unitree_sdk2py.core.channel.ChannelFactory`` (a process-wide singleton on one domain),
:class:`DdsDomain` can be created several times in one process with different domain ids, so tests
run side by side without hearing each other.
"""

from __future__ import annotations

import threading
from typing import Any

from chip_vla.runtime.errors import ChipRuntimeError

DEFAULT_INTERFACE = "lo"

_CONFIG = """<?xml version="1.0" encoding="UTF-8" ?>
<CycloneDDS><Domain Id="any"><General><Interfaces>{iface}</Interfaces></General></Domain></CycloneDDS>"""
_IFACE = '<NetworkInterface name="{name}" priority="default" multicast="default"/>'
_AUTO = '<NetworkInterface autodetermine="true" priority="default" multicast="default"/>'

_domains_lock = threading.Lock()
_domains: dict[int, Any] = {}  # domain id -> cyclonedds Domain (kept alive for the process; one config per id)


class DdsError(ChipRuntimeError, RuntimeError):
    """DDS could not be set up (bad interface, domain id, ...)."""


def _domain(domain_id: int, interface: str | None) -> None:
    from cyclonedds.core import DDSException
    from cyclonedds.domain import Domain

    if not 0 <= domain_id <= 232:
        raise DdsError(f"DDS domain id must be in [0, 232], got {domain_id}")
    with _domains_lock:
        if domain_id in _domains:
            return
        iface = _AUTO if interface is None else _IFACE.format(name=interface)
        try:
            _domains[domain_id] = Domain(domain_id, _CONFIG.format(iface=iface))
        except DDSException as e:
            raise DdsError(f"cannot create DDS domain {domain_id} on interface {interface!r}: {e}") from e


class RawWriter:
    """Writes pre-encoded samples (4-byte CDR header + payload) to one topic."""

    def __init__(self, participant, name: str, idl_type: type) -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        self.name = name
        self._topic = Topic(participant, name, idl_type)
        self._writer = DataWriter(participant, self._topic)
        from cyclonedds._clayer import ddspy_write

        self._write = ddspy_write

    def write(self, sample: bytes) -> None:
        if len(sample) % 4:
            sample = sample + b"\x00" * (4 - len(sample) % 4)
        ret = self._write(self._writer._ref, sample)
        if ret < 0:
            raise DdsError(f"DDS write on {self.name!r} failed with code {ret}")


class RawReader:
    """Takes samples of one topic as bytes (valid samples only)."""

    def __init__(self, participant, name: str, idl_type: type, depth: int | None = None) -> None:
        from cyclonedds.core import InstanceState, SampleState, ViewState
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.name = name
        self._topic = Topic(participant, name, idl_type)
        qos = Qos(Policy.History.KeepLast(depth)) if depth else None
        self._reader = DataReader(participant, self._topic, qos=qos)
        from cyclonedds._clayer import ddspy_take

        self._take = ddspy_take
        self._mask = SampleState.Any | ViewState.Any | InstanceState.Any

    def take(self, n: int = 64) -> list[bytes]:
        """Up to ``n`` pending samples, oldest first."""
        ret = self._take(self._reader._ref, self._mask, n)
        if isinstance(ret, int):
            raise DdsError(f"DDS take on {self.name!r} failed with code {ret}")
        return [data for data, info in ret if info.valid_data]

class DdsDomain:
    """A participant on ``domain_id`` over ``interface`` (None: let cyclonedds choose)."""

    def __init__(self, domain_id: int, interface: str | None = DEFAULT_INTERFACE) -> None:
        from cyclonedds.core import DDSException
        from cyclonedds.domain import DomainParticipant

        _domain(domain_id, interface)
        self.domain_id = domain_id
        self.interface = interface
        try:
            self.participant = DomainParticipant(domain_id)
        except DDSException as e:
            raise DdsError(f"cannot join DDS domain {domain_id}: {e}") from e

    def writer(self, topic: str, idl_type: type) -> RawWriter:
        return RawWriter(self.participant, topic, idl_type)

    def reader(self, topic: str, idl_type: type, depth: int | None = None) -> RawReader:
        return RawReader(self.participant, topic, idl_type, depth)
