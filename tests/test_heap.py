"""fgslam.runtime.heap: freed heap pages go back to the OS (glibc only; elsewhere the calls do nothing)."""
import numpy as np
import pytest

from fgslam.runtime.heap import _LIBC, limit_heaps, release_freed


def resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


@pytest.mark.skipif(_LIBC is None, reason="needs glibc")
def test_release_freed_returns_the_pages_of_freed_transients():
    assert limit_heaps()
    kept = []
    for _ in range(300):        # heap-sized transients (80 kB) freed between small arrays that stay
        transients = [np.ones(10_000) for _ in range(200)]
        kept.append(np.ones(2_000))
        del transients
    before = resident_mb()
    assert release_freed()
    assert resident_mb() < before - 5.0
    assert sum(a.sum() for a in kept) == 300 * 2_000      # what was kept is intact
