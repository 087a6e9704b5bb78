"""Where seeded episodes run: a local process pool or a Ray cluster, behind one small interface.

One task is one episode or trial: ``fn(arg)`` with a picklable module-level ``fn`` and an ``arg``
that carries its seed, so the result does not depend on which worker or machine ran it.

* :class:`LocalExecutor` (``--executor local``, the default): ``concurrent.futures`` process pool,
  ``spawn`` start method (a GL context or torch threads must not cross a fork). Nothing to install.
* :class:`RayExecutor` (``--executor ray [--ray-address auto|HOST:PORT]``, extra ``chip_vla[ray]``):
  each task is a Ray task declaring ``cpus_per_task`` CPUs, so Ray never runs more tasks on a node
  than it has CPUs. No address starts a one-machine cluster (``ray.init(num_cpus=workers)``).

Both pin each worker to one BLAS / torch thread (``OMP_NUM_THREADS`` & co. = 1 and
``torch.set_num_threads(1)`` when torch is loaded) and one llvmpipe thread (``LP_NUM_THREADS``).

Fault tolerance: a task whose worker process dies (killed, OOM, node lost) is submitted again, at
most ``max_retries`` times; after that its :class:`Outcome` has ``lost=True`` (the caller records
it as failure mode ``worker_lost``). ``retries`` counts the resubmissions. An exception raised
*by* ``fn`` is not retried: it is re-raised in the caller, as a plain pool would.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import socket
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from chip_vla.runtime.errors import ChipRuntimeError

EXECUTORS = ("local", "ray")
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")
CONNECT_TIMEOUT_S = 5.0  # TCP probe of --ray-address before ray.init (which may wait much longer)


class ExecutorError(ChipRuntimeError):
    """An executor cannot start (Ray missing, no cluster at the address)."""


@dataclass(frozen=True)
class Outcome:
    """A finished task: its key, ``fn``'s return value (None when lost) and how many attempts it took."""

    key: Any
    value: Any
    attempts: int  # 1 = ran once; > 1 = its worker died that many times minus one
    lost: bool = False  # its worker died on every attempt (failure mode ``worker_lost``)
    reason: str | None = None  # the last worker failure, when there was one


class Executor(Protocol):
    """Runs ``fn(arg)`` tasks on workers; results come back in completion order."""

    name: str
    slots: int  # tasks that run at the same time (the caller keeps this many in flight)
    retries: int  # resubmissions after a worker died, so far

    def submit(self, key: Any, fn: Callable[[Any], Any], arg: Any) -> None: ...

    def in_flight(self) -> int: ...

    def wait_one(self) -> Outcome: ...

    def close(self) -> None: ...


def pin_threads() -> None:
    """One compute thread in this process (called first in every worker task)."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(1)


def _run_pinned(fn: Callable[[Any], Any], arg: Any) -> Any:
    pin_threads()
    return fn(arg)


@dataclass
class _Task:
    key: Any
    fn: Callable[[Any], Any]
    arg: Any
    attempts: int = 0


# ----------------------------------------------------------------------------- local
class LocalExecutor:
    """``workers`` spawned processes on this machine (today's pool); a dead worker's tasks are resubmitted."""

    name = "local"

    def __init__(self, workers: int = 1, max_retries: int = 2) -> None:
        if workers < 1 or max_retries < 0:
            raise ValueError(f"LocalExecutor: workers must be >= 1 and max_retries >= 0, got {workers}, {max_retries}")
        self.slots, self.max_retries, self.retries = workers, max_retries, 0
        self._pool: cf.ProcessPoolExecutor | None = None
        self._futs: dict[cf.Future, _Task] = {}
        self._ready: list[Outcome] = []

    def _ensure_pool(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            for var in THREAD_VARS:  # inherited by the spawned processes
                os.environ.setdefault(var, "1")
            self._pool = cf.ProcessPoolExecutor(max_workers=self.slots, mp_context=mp.get_context("spawn"))
        return self._pool

    def _start(self, t: _Task) -> None:
        t.attempts += 1
        self._futs[self._ensure_pool().submit(_run_pinned, t.fn, t.arg)] = t

    def submit(self, key: Any, fn: Callable[[Any], Any], arg: Any) -> None:
        self._start(_Task(key, fn, arg))

    def in_flight(self) -> int:
        return len(self._futs) + len(self._ready)

    def wait_one(self) -> Outcome:
        while not self._ready:
            if not self._futs:
                raise RuntimeError("wait_one() with no task in flight")
            done, _ = cf.wait(list(self._futs), return_when=cf.FIRST_COMPLETED)
            broken = []
            for fut in done:
                t = self._futs.pop(fut)
                try:
                    self._ready.append(Outcome(t.key, fut.result(), t.attempts))
                except cf.process.BrokenProcessPool as e:
                    broken.append((t, f"worker process died: {e}"))
            if broken:  # one dead worker breaks the whole pool: every unfinished task goes to a new one
                broken += [(t, "its pool broke (another worker died)") for t in self._futs.values()]
                self._futs.clear()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
                for t, why in broken:
                    self._retry_or_lose(t, why)
        return self._ready.pop(0)

    def _retry_or_lose(self, t: _Task, why: str) -> None:
        if t.attempts > self.max_retries:
            self._ready.append(Outcome(t.key, None, t.attempts, lost=True, reason=why))
        else:
            self.retries += 1
            self._start(t)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._futs.clear()


# ----------------------------------------------------------------------------- ray
def _probe(address: str) -> None:
    """Fail fast when HOST:PORT does not accept TCP connections (ray.init would wait for minutes)."""
    host, _, port = address.rpartition(":")
    if address.startswith("ray://") or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ExecutorError(_no_cluster(address, f"{type(e).__name__}: {e}")) from None


def _no_cluster(address: str, why: str) -> str:
    return (f"--ray-address {address}: no Ray cluster there ({why}); start a head node on that machine with "
            f"'ray start --head --port=6379' (then 'ray start --address=HEAD:6379' on the others), "
            f"or leave --ray-address out to start a one-machine cluster")


class RayExecutor:
    """Tasks on a Ray cluster (``address``) or a one-machine cluster of ``workers`` CPUs (``address=None``)."""

    name = "ray"

    def __init__(self, workers: int = 2, address: str | None = None, cpus_per_task: float = 1.0,
                 max_retries: int = 2) -> None:
        if workers < 1 or max_retries < 0 or cpus_per_task <= 0:
            raise ValueError("RayExecutor: workers >= 1, max_retries >= 0 and cpus_per_task > 0 are required, got "
                             f"{workers}, {max_retries}, {cpus_per_task}")
        try:
            import ray
        except ImportError:
            raise ExecutorError("--executor ray needs Ray: pip install 'chip_vla[ray]' (or use --executor local)") \
                from None
        self._ray = ray
        self.max_retries, self.retries, self.cpus_per_task = max_retries, 0, cpus_per_task
        t0 = time.perf_counter()
        self._owns = not ray.is_initialized()
        if self._owns:
            env = {"env_vars": {v: "1" for v in THREAD_VARS}}
            if address is not None:
                _probe(address)
            try:
                ray.init(address=address, num_cpus=workers if address is None else None, runtime_env=env,
                         include_dashboard=False, log_to_driver=False, configure_logging=False)
            except ConnectionError as e:
                raise ExecutorError(_no_cluster(address or "auto", str(e).splitlines()[0])) from None
        self.init_s = time.perf_counter() - t0
        cpus = float(ray.cluster_resources().get("CPU", workers))
        self.slots = max(1, int(cpus // cpus_per_task))
        self._remote = ray.remote(num_cpus=cpus_per_task, max_retries=0)(_run_pinned)
        self._refs: dict[Any, _Task] = {}
        self._lost_errors = tuple(getattr(ray.exceptions, n) for n in (
            "WorkerCrashedError", "NodeDiedError", "LocalRayletDiedError", "ObjectLostError", "OwnerDiedError")
            if hasattr(ray.exceptions, n))

    def _start(self, t: _Task) -> None:
        t.attempts += 1
        self._refs[self._remote.remote(t.fn, t.arg)] = t

    def submit(self, key: Any, fn: Callable[[Any], Any], arg: Any) -> None:
        self._start(_Task(key, fn, arg))

    def in_flight(self) -> int:
        return len(self._refs)

    def wait_one(self) -> Outcome:
        ray = self._ray
        while True:
            if not self._refs:
                raise RuntimeError("wait_one() with no task in flight")
            (ref,), _ = ray.wait(list(self._refs), num_returns=1)
            t = self._refs.pop(ref)
            try:
                return Outcome(t.key, ray.get(ref), t.attempts)
            except self._lost_errors as e:
                why = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                if t.attempts > self.max_retries:
                    return Outcome(t.key, None, t.attempts, lost=True, reason=why)
                self.retries += 1
                self._start(t)
            except ray.exceptions.RayTaskError as e:
                raise e.as_instanceof_cause() from None

    def close(self) -> None:
        for ref in self._refs:
            self._ray.cancel(ref, force=True)
        self._refs.clear()
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


# ----------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class ExecutorSpec:
    """What ``--executor`` / ``--workers`` / ``--ray-address`` asked for (picklable, no engine started)."""

    kind: str = "local"  # 'local' | 'ray'
    workers: int = 1  # local: pool processes; ray without address: CPUs of the one-machine cluster
    ray_address: str | None = None  # 'auto' or HOST:PORT of a running head node; None: start one here
    cpus_per_task: float = 1.0  # CPUs each task declares to Ray (one sim + one GL context)
    max_retries: int = 2  # resubmissions of a task whose worker died, before it is 'worker_lost'

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.kind!r}")
        if self.ray_address is not None and self.kind != "ray":
            raise ValueError("--ray-address needs --executor ray")

    def make(self) -> Executor:
        if self.kind == "ray":
            return RayExecutor(self.workers, self.ray_address, self.cpus_per_task, self.max_retries)
        return LocalExecutor(self.workers, self.max_retries)


def run_all(ex: Executor, fn: Callable[[Any], Any], items: Iterable[tuple[Any, Any]],
            on_done: Callable[[Outcome], None] | None = None) -> Iterator[Outcome]:
    """Submit ``(key, arg)`` items keeping ``ex.slots`` in flight; yield outcomes in completion order."""
    it = iter(items)
    for key, arg in it:
        ex.submit(key, fn, arg)
        if ex.in_flight() >= ex.slots:
            break
    while ex.in_flight():
        o = ex.wait_one()
        if on_done is not None:
            on_done(o)
        yield o
        for key, arg in it:
            ex.submit(key, fn, arg)
            break


def add_executor_arguments(p) -> None:
    """``--executor``, ``--ray-address`` on an argparse parser (``--workers`` is the command's own)."""
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where episodes run: 'local' process pool (default) or a Ray cluster "
                        "(pip install 'chip_vla[ray]'; docs/scale.md)")
    p.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                   help="with --executor ray: a running cluster ('auto' or the head node's HOST:PORT); "
                        "default: start a one-machine cluster of --workers CPUs")
