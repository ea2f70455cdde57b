"""Payloads written straight into Zenoh shared memory, for consumers on the same host.

A plain `bytes` put costs three copies of a frame on the publisher (the joined payload,
Zenoh's own `ZBytes`, then Zenoh's transport copy into its shared-memory pool), two of them
into freshly allocated, page-faulting memory. Here a message is laid out once into a reused
scratch buffer and copied once into a buffer of this process's `ShmProvider`; Zenoh then
sends only a descriptor to a subscriber on this host (and the bytes themselves to one on
another host). Measured on 1,085,440-byte frames at 30 Hz, cold as in a real stream, on a
loaded 2-core machine: 1.17 ms to encode and wrap a frame as bytes, 0.47 ms this way.

zenoh-python (1.10) has no buffer protocol on `ZShmMut`, so the scratch copy cannot be
skipped: `__setitem__` takes `bytes` or `bytearray` only.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import zenoh

from rvdslam.runtime.codec import Packed

log = logging.getLogger("rvdslam")

POOL_BYTES = 32 * 2**20  # ~30 frames of 1 MB in flight; Zenoh's own default pool is 16 MiB
MIN_BYTES = 64 * 2**10  # below this the scratch copy costs more than Zenoh's own path

_lock = threading.Lock()
_provider: Any = None  # this process's zenoh.shm.ShmProvider, made on first use
_failed = False  # shared memory is unavailable here: say so once, then use bytes


def _shared_provider() -> Any:
    global _provider, _failed
    with _lock:
        if _provider is None and not _failed:
            try:
                from zenoh import shm

                _provider = shm.ShmProvider.default_backend(POOL_BYTES)
            except (ImportError, zenoh.ZError) as exc:
                _failed = True
                log.warning("no Zenoh shared memory here (%s): frames go as bytes", exc)
        return _provider


class ShmWriter:
    """Turns packed messages of one outlet into payloads, in shared memory when it can.

    A message goes as plain bytes when it is small, when the pool is full (consumers still
    hold earlier frames: never wait for them, a realtime link must not block) or when this
    process has no shared memory; `fallbacks` counts the large ones that did.
    """

    def __init__(self, provider: Any = None) -> None:
        self._provider = provider  # None: this process's shared one
        self._scratch = bytearray()
        self.fallbacks = 0

    def payload(self, packed: Packed) -> bytes | zenoh.ZBytes:
        if packed.size < MIN_BYTES:
            return packed.to_bytes()
        provider = self._provider or _shared_provider()
        if provider is None:
            return packed.to_bytes()
        from zenoh import shm

        try:
            buf = provider.alloc(packed.size, shm.GarbageCollect())
        except zenoh.ZError:
            self.fallbacks += 1
            return packed.to_bytes()
        if len(self._scratch) != packed.size:
            self._scratch = bytearray(packed.size)
        packed.write_into(memoryview(self._scratch))
        buf[0 : packed.size] = self._scratch
        return zenoh.ZBytes(buf)
