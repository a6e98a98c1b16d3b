"""Where the chunks of a resumable loop run: in this process, or as tasks on a Ray cluster.

``resumable_chunks`` hands an executor the chunks still to do; the executor yields each chunk's
result as it finishes, and only the driver (this process) writes files. The chunk function must
be self-contained (a closure over arrays, configs and the generator: Ray ships it to the
workers with cloudpickle once, as an object reference; nothing of it touches our file formats).

``RayExecutor`` connects to a cluster (``address``: ``"auto"`` for the one this machine belongs
to, ``"ray://host:10001"`` / ``"host:6379"`` for another) or starts a local one
(``"local"``). A task whose worker process dies is retried by Ray (``max_retries``), so a killed
worker costs one chunk. Ray is imported only when a ``RayExecutor`` is made.

Work that is not a resumable loop (Phi's facet batches, once per evaluation; the cache stage's
decode of the FEM nodes; the switch points, per edge) goes through ``gather`` (the results in
the order of the ranges) where ``remote(executor)`` says the tasks run elsewhere, and keeps its
in-process code otherwise. What many ``map`` calls read (the generator, a Phi level's fixed
arrays) goes to the workers once, with ``share``.
"""

from __future__ import annotations

import logging
import os
import socket
from typing import Callable, Iterator, Sequence

import torch

from shapespace.errors import InputError

log = logging.getLogger(__name__)

Chunk = Callable[[int, int], dict]

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "Shared", "check_reachable", "gather", "make_executor",
           "remote"]


class Shared:
    """A value the tasks of many ``map`` calls read (``get`` where the task runs), sent once."""

    def __init__(self, value):
        self._value = value

    def get(self):
        return self._value


class Executor:
    """Runs ``compute(start, stop)`` over ``ranges``; yields (index into ranges, result)."""

    name = "local"

    def map(self, compute: Chunk, ranges: Sequence[tuple[int, int]]) -> Iterator[tuple[int, dict]]:
        raise NotImplementedError

    def share(self, value) -> Shared:
        """``value`` for the chunk functions of later ``map`` calls to capture (``.get()``)."""
        return Shared(value)

    def close(self) -> None:
        pass


def remote(executor: Executor | None) -> Executor | None:
    """``executor`` when its tasks run outside this process (a ``RayExecutor``), else None (no
    executor, a ``LocalExecutor``): the caller then keeps its in-process code path."""
    return None if executor is None or isinstance(executor, LocalExecutor) else executor


class LocalExecutor(Executor):
    """In this process, in order."""

    def map(self, compute: Chunk, ranges: Sequence[tuple[int, int]]) -> Iterator[tuple[int, dict]]:
        for i, (s, e) in enumerate(ranges):
            yield i, compute(s, e)


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """Raise a one-line InputError within ``timeout`` seconds when nothing listens at a head
    address ("host:port", "ray://host:port"): Ray itself retries such an address for minutes
    before it gives up. "local", "auto" and addresses without a port are left to Ray."""
    if address in ("local", "auto"):
        return
    host, sep, port = address.split("://", 1)[-1].rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        why = e.strerror or type(e).__name__
        raise InputError("--ray", f"nothing answers at {address!r} ({why}); start the head there "
                                  "(`ray start --head`) or check the address") from None


def gather(executor: Executor, compute: Chunk, ranges: Sequence[tuple[int, int]]) -> list:
    """``executor.map`` to the end: the results in the order of ``ranges``, whatever order the
    chunks finished in."""
    out: list = [None] * len(ranges)
    for i, r in executor.map(compute, ranges):
        out[i] = r
    return out


#: in each Ray worker process, the values of the latest ``_RayShared`` read there (by object id)
_SHARED: dict[str, object] = {}
_SHARED_KEPT = 4


class _RayShared(Shared):
    """A value in Ray's object store; a worker process deserialises it once (the generator, a
    level's arrays: not again for every task of every evaluation) and keeps the latest few."""

    def __init__(self, ref):
        self.ref = ref

    def get(self):
        key = self.ref.hex()
        if key not in _SHARED:
            import ray

            while len(_SHARED) >= _SHARED_KEPT:
                _SHARED.pop(next(iter(_SHARED)))
            _SHARED[key] = ray.get(self.ref)
        return _SHARED[key]


def _run_chunk(compute: Chunk, start: int, stop: int, threads: int) -> dict:
    """A Ray task's body: the chunk with a fixed torch thread count (the results of a chunk
    depend on it in the last digits; the driver's count makes them equal to a local run's)."""
    torch.set_num_threads(max(1, threads))
    return compute(start, stop)


class RayExecutor(Executor):
    """Chunks as Ray tasks (one CPU each unless ``cpus_per_task``), results in completion order.

    ``address``: "local" starts a Ray instance on this machine (``num_cpus`` workers, default
    all cores) bound to 127.0.0.1; anything else is passed to ``ray.init(address=...)``.
    ``threads``: torch threads inside a task (default ``cpus_per_task``)."""

    name = "ray"

    def __init__(self, address: str = "local", num_cpus: int | None = None, cpus_per_task: int = 1,
                 max_retries: int = 3, threads: int | None = None):
        try:
            import ray
        except ImportError:
            raise InputError("--ray", "Ray is not installed (pip install 'shapespace[ray]')") from None
        self._ray = ray
        self.cpus_per_task, self.max_retries = int(cpus_per_task), int(max_retries)
        self.threads = int(threads or cpus_per_task)
        self._started = False
        if not ray.is_initialized():
            check_reachable(address)
            kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
            try:
                if address == "local":
                    ray.init(num_cpus=num_cpus, _node_ip_address="127.0.0.1", **kw)
                else:
                    ray.init(address=address, **kw)
            except Exception as e:  # no cluster there, a refused port, a bad address: one line
                msg = " ".join(str(e).split())[:160]
                raise InputError("--ray", f"cannot start or reach Ray at {address!r} ({type(e).__name__}: {msg})") from None
            self._started = True
        res = ray.cluster_resources()
        log.info("Ray: %s CPUs in the cluster", res.get("CPU", 0))

    def map(self, compute: Chunk, ranges: Sequence[tuple[int, int]]) -> Iterator[tuple[int, dict]]:
        ray = self._ray
        task = ray.remote(num_cpus=self.cpus_per_task, max_retries=self.max_retries)(_run_chunk)
        ref = ray.put(compute)  # shipped once, not once per task
        pending = {task.remote(ref, s, e, self.threads): i for i, (s, e) in enumerate(ranges)}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for d in done:
                    yield pending.pop(d), ray.get(d)
        finally:
            for r in pending:  # the driver stopped early (an error, a kill): stop the rest
                ray.cancel(r, force=True)

    def share(self, value) -> Shared:
        return _RayShared(self._ray.put(value))

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def make_executor(ray: str | None) -> Executor:
    """``None``: this process; "local", "auto" or an address: a :class:`RayExecutor`. The
    environment variable SHAPESPACE_RAY_CPUS caps a local instance's CPUs."""
    if not ray:
        return LocalExecutor()
    cpus = os.environ.get("SHAPESPACE_RAY_CPUS")
    return RayExecutor(ray, num_cpus=int(cpus) if cpus else None)
