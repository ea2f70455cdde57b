"""Where a thread's wall time goes: on a core, waiting for a core, or neither (blocked).

Linux keeps per thread, in `/proc/thread-self/schedstat`, the nanoseconds it ran and the
nanoseconds it sat runnable in the scheduler's queue. Over a stretch of wall time, what is in
neither was spent blocked: in CPython that is waiting for the GIL (or a lock, or I/O). That is
the split `rvdslam` reports per node to say why a step took longer than its CPU time. One
`pread` of an open file costs about 0.5 us (measured on this 2-core machine), so it is read
around every message. Elsewhere (no procfs) the core wait reads as 0.
"""

from __future__ import annotations

import os
import threading

_local = threading.local()


def _fd() -> int | None:
    """This thread's schedstat file, opened once per thread (-1: not available here)."""
    fd = getattr(_local, "fd", None)
    if fd is None:
        try:
            fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            fd = -1
        _local.fd = fd
    return fd if fd >= 0 else None


def core_wait_s() -> float:
    """Seconds this thread has waited, runnable, for a core since it started (0 elsewhere)."""
    fd = _fd()
    if fd is None:
        return 0.0
    try:
        fields = os.pread(fd, 64, 0).split()
        return int(fields[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


def close() -> None:
    """Close this thread's schedstat file (call from the thread, as it ends)."""
    fd = getattr(_local, "fd", None)
    if fd is not None and fd >= 0:
        os.close(fd)
    _local.fd = None
