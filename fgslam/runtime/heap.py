"""Resident memory that follows what a run holds, not what it once held (glibc's allocator).

A run frees large transients (renders, gradients, flow fields, BA Jacobians) between long-lived keyframe
arrays. glibc keeps such freed pages mapped, in one heap per thread that allocates (up to 8 per core), so
the process's RSS grows with the video although what it holds grows less: 1,000 synthetic frames, full
pipeline, peak RSS +0.66 MB per frame against 0.42 MB per frame of live keyframe arrays (docs/RESULTS.md).
Two calls through ctypes (no library wraps them): fewer heaps, and freed pages handed back after each
keyframe. Elsewhere than glibc both do nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_ARENA_MAX = -8        # mallopt parameter (malloc.h)


def _glibc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, "malloc_trim") and hasattr(libc, "mallopt") else None


_LIBC = _glibc()


def limit_heaps(count: int = 2) -> bool:
    """Threads that start allocating from now on share at most `count` heaps (a run's threads: the frame
    loop, the mapping thread, torch's and numba's workers). Returns whether the allocator took it."""
    return bool(_LIBC is not None and _LIBC.mallopt(M_ARENA_MAX, int(count)))


def release_freed() -> bool:
    """Hand the heaps' free pages back to the OS (`malloc_trim(0)`); returns whether any were."""
    return bool(_LIBC is not None and _LIBC.malloc_trim(0))
