"""Process-wide settings that make the CPU paths faster: glibc's allocator keeps freed memory.

Torch frees its large activation buffers after every step (a decode of a few dozen latents on
the full template is hundreds of MB). glibc serves any allocation over its dynamic mmap
threshold (at most 32 MB) by a fresh ``mmap`` and returns it with ``munmap`` when freed, so
every step the kernel maps and zeroes those pages again, in system time that can rival the
computation's (``benchmarks/bench_allocator.py`` prints both allocators' times on a geodesic
optimisation; docs/benchmarks.md has a run). ``keep_freed_memory`` raises the mmap threshold to
1 GB and the trim threshold to 2 GB (``mallopt``), so freed buffers stay in the heap and the
next step reuses them; the price is that a process's resident size stays near its peak. Reuse
sets in after a few steps, not at once: until the heap has grown past the step's working set,
small allocations made in between split the freed chunks and a large one still takes new pages.

The CLI calls it first thing; library users call it once (a no-op where the C library is not
glibc).

Also here: :class:`Job` and :func:`checkpoint`, the cooperative cancellation of long work (the
explorer stops an export whose client went away; the loops that take the time check in).
"""

from __future__ import annotations

import contextvars
import ctypes
import ctypes.util
import logging
import queue
import threading
import time
from concurrent.futures import Executor, Future

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_done = False


def keep_freed_memory(mmap_threshold: int = 1 << 30, trim_threshold: int = 1 << 31) -> bool:
    """Keep freed memory below ``trim_threshold`` bytes in the heap and serve allocations below
    ``mmap_threshold`` from it. Returns whether glibc took the settings (False elsewhere)."""
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold))) and bool(
            libc.mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))
    except (OSError, AttributeError):  # not glibc: nothing to tune
        return False
    _done = ok
    log.debug("glibc mallopt: mmap threshold %d, trim threshold %d: %s", mmap_threshold, trim_threshold, ok)
    return ok


def release_freed_memory() -> bool:
    """Give the heap's free memory back to the system now (glibc ``malloc_trim(0)``), e.g.
    between the stages of a build: each stage then reuses its own buffers, and one stage's
    freed buffers, cut up by the next stage's differently sized ones, do not add up to a
    resident size above either. Returns whether anything was released (False elsewhere)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.malloc_trim(0))
    except (OSError, AttributeError):
        return False




# -- cooperative cancellation of long work ----------------------------------------------------


class Cancelled(Exception):
    """Raised at a :func:`checkpoint` once the running :class:`Job` was cancelled or ran past
    its time limit (``reason`` says which)."""

    def __init__(self, reason: str = "cancelled"):
        super().__init__(reason)
        self.reason = reason


class Job:
    """A unit of long work that may be stopped from another thread: run it inside ``with job:``
    (in the thread doing the work); every :func:`checkpoint` it passes counts one step of
    ``progress`` and raises :class:`Cancelled` once ``cancel()`` was called or ``time_limit``
    seconds have gone by. The loops that take the time (flow steps, frames written or rendered)
    call ``checkpoint()``; outside a job it costs a context-variable lookup and does nothing."""

    def __init__(self, time_limit: float | None = None):
        self.deadline = None if time_limit is None else time.monotonic() + float(time_limit)
        self.progress = 0
        self.reason: str | None = None
        self._token = None

    def cancel(self, reason: str = "cancelled") -> None:
        if self.reason is None:
            self.reason = reason

    def check(self) -> None:
        self.progress += 1
        if self.reason is None and self.deadline is not None and time.monotonic() > self.deadline:
            self.reason = "time limit"
        if self.reason is not None:
            raise Cancelled(self.reason)

    def __enter__(self) -> Job:
        self._token = _JOB.set(self)
        return self

    def __exit__(self, *exc) -> None:
        _JOB.reset(self._token)


_JOB: contextvars.ContextVar[Job | None] = contextvars.ContextVar("shapespace_job", default=None)


def checkpoint() -> None:
    """One step of the running :class:`Job` (if any): raises :class:`Cancelled` when it was
    cancelled or is past its time limit."""
    job = _JOB.get()
    if job is not None:
        job.check()


class DaemonPool(Executor):
    """A thread pool whose workers never hold up the process's exit: ``ThreadPoolExecutor``'s
    threads are joined when the interpreter ends, so one stuck in a call that cannot be
    cancelled (a C library's loop) would keep a stopped server's process alive for as long as
    that call runs. ``workers`` threads, started as work arrives."""

    def __init__(self, workers: int, name: str = "pool"):
        self._workers, self._name = max(1, int(workers)), name
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, fn, /, *args, **kwargs) -> Future:
        with self._lock:
            if self._closed:
                raise RuntimeError("cannot submit to a closed pool")
            f: Future = Future()
            self._queue.put((f, fn, args, kwargs))
            if len(self._threads) < self._workers:
                t = threading.Thread(target=self._work, name=f"{self._name}-{len(self._threads)}", daemon=True)
                self._threads.append(t)
                t.start()
            return f

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            f, fn, args, kwargs = item
            if not f.set_running_or_notify_cancel():
                continue
            try:
                f.set_result(fn(*args, **kwargs))
            except BaseException as e:  # noqa: BLE001 - handed to whoever waits on the future
                f.set_exception(e)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._closed = True
            threads = list(self._threads)
        if cancel_futures:
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is not None:
                    item[0].cancel()
        for _ in threads:
            self._queue.put(None)
        if wait:
            for t in threads:
                t.join()


__all__ = ["Cancelled", "DaemonPool", "Job", "checkpoint", "keep_freed_memory", "release_freed_memory"]
