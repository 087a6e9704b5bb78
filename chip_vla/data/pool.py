"""What the recorder needs from a pool of episode workers, and the plain local pool it uses by default.

:func:`chip_vla.data.recorder.record_episodes` (``workers > 1``) runs each episode's source in a
worker and writes the returned frames in this process. Any object with this small interface will
do; :class:`chip_vla.runtime.executor.LocalExecutor` and ``RayExecutor`` (retries after a worker
died, a Ray cluster) satisfy it structurally, and ``chip-vla collect --executor`` passes them in.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol


class PoolOutcome(Protocol):
    key: Any
    value: Any  # fn(arg); None when lost
    attempts: int
    lost: bool  # the worker died on every attempt
    reason: str | None


class EpisodePool(Protocol):
    """Runs ``fn(arg)`` tasks; :meth:`wait_one` returns the next finished one (any order)."""

    slots: int  # tasks to keep in flight

    def submit(self, key: Any, fn: Callable[[Any], Any], arg: Any) -> None: ...

    def in_flight(self) -> int: ...

    def wait_one(self) -> PoolOutcome: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class _Done:
    key: Any
    value: Any
    attempts: int = 1
    lost: bool = False
    reason: str | None = None


class ProcessPool:
    """``slots`` spawned processes, no retries (a worker that dies raises ``BrokenProcessPool``)."""

    def __init__(self, slots: int) -> None:
        self.slots = slots
        self._pool = cf.ProcessPoolExecutor(max_workers=slots, mp_context=mp.get_context("spawn"))
        self._futs: dict[cf.Future, Any] = {}

    def submit(self, key: Any, fn: Callable[[Any], Any], arg: Any) -> None:
        self._futs[self._pool.submit(fn, arg)] = key

    def in_flight(self) -> int:
        return len(self._futs)

    def wait_one(self) -> _Done:
        (fut, *_), _ = cf.wait(list(self._futs), return_when=cf.FIRST_COMPLETED)
        return _Done(self._futs.pop(fut), fut.result())

    def close(self) -> None:
        for fut in self._futs:
            fut.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)
