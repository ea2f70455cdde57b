"""Hand the memory a finished node freed back to the operating system.

glibc's malloc keeps freed blocks in its arenas for reuse, so a process's RSS stays at its
high-water mark after a node drops its buffers; `malloc_trim(0)` returns the free pages
(the call releases the GIL: the other nodes run on). Measured on the main job over 20 deg,
called after each node ends, alternated runs: peak 581 and 581 MB without, 541 and 531 with;
a `gc.collect()` first gave 529 and 534 (no more) and held the GIL 0.1-0.2 s a call. Where
the C library has no `malloc_trim` (macOS, musl) this does nothing.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable


def _malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL(None).malloc_trim  # glibc's
    except (OSError, AttributeError):
        return None


MALLOC_TRIM = _malloc_trim()


def release_freed_memory() -> bool:
    """Return free heap pages to the operating system; False where that is not possible."""
    if MALLOC_TRIM is None:
        return False
    MALLOC_TRIM(0)
    return True
