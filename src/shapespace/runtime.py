"""Process-wide settings that make the CPU paths faster: glibc's allocator keeps freed memory.

Torch frees its large activation buffers after every step (a decode of a few dozen latents on
the full template is hundreds of MB). glibc serves any allocation over its dynamic mmap
threshold (at most 32 MB) by a fresh ``mmap`` and returns it with ``munmap`` when freed, so
every step the kernel maps and zeroes those pages again. ``benchmarks/bench_allocator.py`` (a
geodesic optimisation: 8 edges, 8 nodes, 20 steps, 2 threads) printed 21.5 s wall, 20.7 s of it
system time, against 12.2 s and 0.6 s with the settings below (1.76x). ``keep_freed_memory`` raises the mmap threshold to
1 GB and the trim threshold to 2 GB (``mallopt``), so freed buffers stay in the heap and the
next step reuses them; the price is that a process's resident size stays near its peak. Reuse
sets in after a few steps, not at once: until the heap has grown past the step's working set,
small allocations made in between split the freed chunks and a large one still takes new pages.

The CLI calls it first thing; library users call it once (a no-op where the C library is not
glibc).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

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


__all__ = ["keep_freed_memory", "release_freed_memory"]
