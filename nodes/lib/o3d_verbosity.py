"""Open3D's log level lowered around a call, and restored after, for every thread at once.

Open3D has one process-wide level. Its own `VerbosityContextManager` restores the level it
found on entry, so two threads inside overlapping calls (the mapper and a frame-to-model
tracker both ray-cast) can leave it lowered for good; here the first to enter lowers it and
the last to leave restores it.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import open3d as o3d

_lock = threading.Lock()
_depth = 0
_saved = o3d.utility.VerbosityLevel.Warning


@contextmanager
def errors_only() -> Iterator[None]:
    """Only Open3D errors are printed inside the block (warnings are dropped)."""
    global _depth, _saved
    with _lock:
        if _depth == 0:
            _saved = o3d.utility.get_verbosity_level()
            o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                o3d.utility.set_verbosity_level(_saved)
