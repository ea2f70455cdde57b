"""Freed heap memory goes back to the operating system (runtime/memory.py)."""

from __future__ import annotations

import numpy as np
import pytest

from rvdslam.runtime.memory import MALLOC_TRIM, release_freed_memory


def rss_mb() -> float:
    """This process's resident set size [MiB]."""
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS")) / 1024


@pytest.mark.skipif(MALLOC_TRIM is None, reason="the C library has no malloc_trim")
def test_freed_blocks_below_a_live_one_are_returned() -> None:
    # 64 KB blocks come from the heap (below glibc's mmap threshold); the last one stays
    # alive, so the heap cannot shrink from its top and the freed pages stay resident
    blocks = [np.ones(8192) for _ in range(3200)]  # 210 MB
    keep = blocks[-1]
    del blocks
    before = rss_mb()
    assert release_freed_memory()
    assert before - rss_mb() > 100, "malloc_trim returned less than half of 210 MB"
    assert keep.sum() == 8192
