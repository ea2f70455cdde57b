"""Shared memory for links between processes of one host: arrays written once, read in place.

A producer (`SlotWriter`, one per output) owns a ring of equal slots in one segment of
/dev/shm. A large message's arrays are copied once into a free slot and only the codec's
header travels over Zenoh, naming the segment, the slot and the slot's stamp (a number that
grows with every write). A consumer (`SlotReader`, one per input) maps the segment read-only,
checks the descriptor against it (a peer cannot make it read outside the segment) and builds
the message's arrays as views into the slot, which it releases once the last of them is
garbage collected.

Slot reuse is tied to the consumers: each reader owns a small segment of cells (per slot the
stamp it released, the stamp it received, and the newest stamp it received) that the producer
maps read-only; it announces it with a liveliness token under the output's key. A slot is free
again once every reader registered when it was written has released it, or has received a
later one without it (a realtime link dropped the descriptor on the way). So a fast producer
waits for a slow lossless consumer - the back-pressure the bytes path gets from Zenoh - and a
slot is never overwritten while a reader holds it. A reader that keeps messages (a node
holding frames) gets copies past half the ring, so it never starves the producer; a producer
that finds no free slot for `SLOT_WAIT_S` (or at once, for a realtime link) sends that message
inline, as bytes, in order with the rest.

Segments are named `rvdslam-<pid>-<n>`: unlinked when their owner closes or is collected, at
interpreter exit, and, if a process was killed, by the next process that creates one.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import logging
import math
import mmap
import os
import re
import struct
import threading
import time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from rvdslam.runtime.codec import CodecError, Layout, frame_header, padding

log = logging.getLogger("rvdslam")

SHM_DIR = Path("/dev/shm")
PREFIX = "rvdslam-"
_NAME = re.compile(r"^rvdslam-(\d+)-(\d+)$")
_HEAD = struct.Struct("<4sIIQQ")  # magic, version, slots, slot size, offset of slot 0
_MAGIC, _VERSION = b"RVDS", 1
_STAMPS_AT = 64  # int64 per slot: the stamp of what it holds, -1 while it is written
PAGE = mmap.PAGESIZE
MIN_BYTES = 64 * 1024  # smaller messages travel inline: a slot saves nothing on them
RING_BYTES = 16 * 2**20  # per output; 1 MB frames get 16 slots
MIN_SLOTS, MAX_SLOTS = 8, 64
SLOT_WAIT_S = 1.0  # a lossless producer waits this long for a slot, then sends bytes
_POLL_S = 0.0005
_CELLS = 2 * MAX_SLOTS + 1  # released[slot], received[slot], newest received
_OFFER = struct.Struct("<I")  # after the cells: the length of what the reader offers, then it


def available() -> bool:
    """Whether this host has POSIX shared memory where this module looks for it."""
    return SHM_DIR.is_dir() and os.access(SHM_DIR, os.W_OK)


def _host() -> str:
    """This boot of this host: a descriptor from another one names nothing here."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()[:8]
    except OSError:
        return os.uname().nodename


HOST = _host()


# --- segments ---------------------------------------------------------------------------
_created: set[str] = set()
_counter = itertools.count()
_swept = False


def _create(size: int) -> tuple[str, mmap.mmap]:
    """A new segment of this process, mapped read-write."""
    global _swept
    if not _swept:
        _swept = True
        sweep_stale()
    name = f"{PREFIX}{os.getpid()}-{next(_counter)}"
    fd = os.open(SHM_DIR / name, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.ftruncate(fd, size)
        mm = mmap.mmap(fd, size)
    finally:
        os.close(fd)
    _created.add(name)
    return name, mm


def attach(name: str, min_size: int = 0) -> mmap.mmap:
    """Another process's segment, mapped read-only; refused unless it is one of ours."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise CodecError(f"shared-memory segment {name!r} is not an rvdslam segment")
    try:
        fd = os.open(SHM_DIR / name, os.O_RDONLY)
    except OSError as exc:
        raise CodecError(
            f"shared-memory segment {name!r}: {exc.strerror} (its producer left?)"
        ) from None
    try:
        size = os.fstat(fd).st_size
        if size < max(min_size, 1):
            raise CodecError(f"shared-memory segment {name!r} has {size} bytes, not {min_size}")
        return mmap.mmap(fd, size, prot=mmap.PROT_READ)
    finally:
        os.close(fd)


def unlink(name: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(SHM_DIR / name)
    _created.discard(name)


def sweep_stale() -> list[str]:
    """Unlink segments left by processes that no longer run (killed before they could)."""
    gone = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(SHM_DIR):
            m = _NAME.match(entry.name)
            if m and not alive(int(m.group(1))):
                unlink(entry.name)
                gone.append(entry.name)
    return gone


def alive(pid: int) -> bool:
    """Whether process `pid` still runs."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@atexit.register
def _unlink_all() -> None:
    """At exit: this process's segments (a forked child leaves its parent's alone)."""
    mine = f"{PREFIX}{os.getpid()}-"
    for name in [n for n in _created if n.startswith(mine)]:
        unlink(name)


def _close(mm: mmap.mmap) -> None:
    """Unmap unless arrays still point into it (then the mapping goes with them)."""
    with contextlib.suppress(BufferError, ValueError):
        mm.close()


# --- the producer's side ----------------------------------------------------------------
@dataclass
class _Cells:
    """A reader's release cells, as the producer sees them (read-only)."""

    name: str
    mm: mmap.mmap
    cells: np.ndarray
    offer: bytes = b""  # what the reader offers besides (`runtime.doorbell`)
    alive: bool = True

    def done_with(self, slot: int, stamp: int) -> bool:
        """Whether this reader released `stamp` in `slot`, or went past it without it."""
        c = self.cells
        if not self.alive or c[slot] >= stamp:
            return True
        return bool(c[2 * MAX_SLOTS] > stamp and c[MAX_SLOTS + slot] < stamp)


@dataclass
class _Loan:
    """A slot lent to a producer (`SlotWriter.loan`): taken until its arrays are collected."""

    used: int  # bytes the loaned arrays take from the slot's start (aligned)
    sent: bool = False  # a message with them went out: a second one gets copies


class _Ring:
    """One segment of `slots` equal slots, and who must release each."""

    def __init__(self, slots: int, slot_size: int) -> None:
        self.slots, self.slot_size = slots, slot_size
        self.base = PAGE
        self.name, self.mm = _create(self.base + slots * slot_size)
        _HEAD.pack_into(self.mm, 0, _MAGIC, _VERSION, slots, slot_size, self.base)
        self.stamps = np.ndarray((slots,), np.int64, buffer=self.mm, offset=_STAMPS_AT)
        self.stamps[:] = -1
        self.bytes = np.frombuffer(self.mm, np.uint8)
        self.holders: list[list[_Cells]] = [[] for _ in range(slots)]
        self.written = [-1] * slots
        self.loans: dict[int, _Loan] = {}
        self.start = self.bytes.ctypes.data + self.base  # the address of slot 0
        self._finalizer = weakref.finalize(self, _drop_segment, self.name, self.mm)

    def free(self, slot: int) -> bool:
        if slot in self.loans:
            return False
        return all(h.done_with(slot, self.written[slot]) for h in self.holders[slot])

    def all_free(self) -> bool:
        return all(self.free(s) for s in range(self.slots))

    def take(self) -> int | None:
        """The first free slot: a consumer that keeps up frees slot 0 before the next message,
        so both ends touch the same memory. Measured at 30 Hz on the loaded machine, copying a
        frame in took 0.27 ms p50 so, 0.30 round robin: a core is cold after 33 ms either way."""
        for slot in range(self.slots):
            if self.free(slot):
                return slot
        return None

    def lend(self, slot: int, specs: list[tuple[str, tuple[int, ...], np.dtype]]) -> dict:
        """Writable arrays of `specs` (name, shape, dtype) one after the other in `slot`, which
        stays taken until the last of them - and of any view of them - is collected."""
        self.stamps[slot] = -1  # being written: a reader that copies without waiting refuses it
        self.holders[slot] = []
        # its own root array: numpy's views of it keep it (not the ring's array) as their base
        root = np.frombuffer(self.mm, np.uint8, self.slot_size, self.base + slot * self.slot_size)
        out, at = {}, 0
        for name, shape, dtype in specs:
            n = math.prod(shape) * dtype.itemsize
            out[name] = root[at : at + n].view(dtype).reshape(shape)
            at += n + padding(n)
        self.loans[slot] = _Loan(at)
        weakref.finalize(root, self.loans.pop, slot, None)
        return out

    def loaned_slot(self, lay: Layout) -> int | None:
        """The lent slot that arrays of `lay` are in, if they are of a loan not yet sent."""
        for _, raw in lay.arrays:
            if len(raw):
                slot = (np.frombuffer(raw, np.uint8).ctypes.data - self.start) // self.slot_size
                loan = self.loans.get(slot)
                if loan is not None and not loan.sent:
                    return slot
        return None

    def write(self, slot: int, stamp: int, lay: Layout, holders: list[_Cells]) -> dict | None:
        """The message's arrays into `slot`, stamped once they are all there: those lent from
        it are there already, the others follow them. Returns the header's `arrays` as
        placed, or None if they do not fit (then the slot is left as it was)."""
        lo = self.base + slot * self.slot_size
        first, end = self.start + slot * self.slot_size, self.start + (slot + 1) * self.slot_size
        loan = self.loans.get(slot)
        if loan is not None and loan.sent:
            loan = None  # an older loan of this slot, sent already: nothing lent now
        at = loan.used if loan is not None else 0
        arrays, copies = dict(lay.header["arrays"]), []
        for name, raw in lay.arrays:
            src = np.frombuffer(raw, np.uint8)
            address, n = src.ctypes.data, len(src)
            if loan is not None and n and first <= address and address + n <= end:
                off = address - first  # filled in place by its producer: no copy
            else:
                off, at = at, at + n + padding(n)
                copies.append((lo + off, src))
            arrays[name] = [*arrays[name][:2], off, *arrays[name][3:]]
        if at > self.slot_size:
            return None
        self.stamps[slot] = -1
        for where, src in copies:
            self.bytes[where : where + len(src)] = src
        if loan is not None:
            loan.sent = True
        self.written[slot], self.holders[slot] = stamp, holders
        self.stamps[slot] = stamp
        return arrays

    def close(self) -> None:
        self._finalizer()


def _drop_segment(name: str, mm: mmap.mmap) -> None:
    unlink(name)
    _close(mm)


def _ring_shape(size: int) -> tuple[int, int]:
    """(slots, slot size) of a ring for messages of `size` bytes, with room to grow."""
    slot_size = -(-(size + size // 4) // PAGE) * PAGE
    return min(MAX_SLOTS, max(MIN_SLOTS, RING_BYTES // slot_size)), slot_size


class SlotWriter:
    """The shared-memory side of one output: its ring and the readers that announced
    themselves under `key` (the output's data key)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self._lock = threading.Lock()
        self._readers: dict[str, _Cells] = {}
        self._ring: _Ring | None = None
        self._retired: list[_Ring] = []
        self._stamp = 0
        self.closed = False
        self.stats = {"in_slots": 0, "loaned": 0, "inline": 0, "no_slot": 0, "waited_s": 0.0}
        self._sub = session.liveliness().declare_subscriber(
            f"{key}/@shm/*", zenoh.handlers.Callback(self._on_token, indirect=False), history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind != zenoh.SampleKind.PUT:
            with self._lock:
                gone = self._readers.pop(name, None)
            if gone is not None:
                gone.alive = False
            return
        try:
            mm = attach(name, _CELLS * 8)
        except CodecError as exc:
            log.warning("output %s: a reader announced %s", self.key, exc)
            return
        cells = np.frombuffer(mm, np.int64, count=_CELLS)
        with self._lock:
            self._readers[name] = _Cells(name, mm, cells, _offer_in(mm))

    def offers(self) -> dict[str, bytes]:
        """What each reader still here offers besides its cells, by name."""
        with self._lock:
            return {n: c.offer for n, c in self._readers.items() if c.offer}

    def _holders(self, skip: frozenset[str]) -> list[_Cells]:
        with self._lock:
            return [c for n, c in self._readers.items() if n not in skip]

    def loan(
        self, specs: Mapping[str, tuple[tuple[int, ...], Any]], skip: frozenset[str] = frozenset()
    ) -> dict[str, np.ndarray] | None:
        """Writable arrays (name -> (shape, dtype)) for one message, in a free slot, that the
        producer fills and sends with no copy; None when no reader would find them in shared
        memory or no slot is free right now (then `payload` copies, waiting on a lossless
        link: a loan never waits, so frames a local consumer keeps cannot stall it)."""
        if self.closed or not self._holders(skip):
            return None
        shapes = [
            (k, tuple(int(n) for n in shape), np.dtype(dt)) for k, (shape, dt) in specs.items()
        ]
        sizes = [math.prod(shape) * dt.itemsize for _, shape, dt in shapes]
        size = sum(n + padding(n) for n in sizes)
        if size < MIN_BYTES:
            return None
        ring = self._ring_for(size)
        slot = ring.take()
        if slot is None:
            self.stats["no_slot"] += 1
            return None
        self.stats["loaned"] += 1
        return ring.lend(slot, shapes)

    def payload(self, lay: Layout, wait: bool, skip: frozenset[str] = frozenset()) -> bytes | None:
        """A descriptor of `lay` written into a slot, or None: send it inline. `wait`: a
        lossless link (wait for a slot); `skip`: readers that are not served over Zenoh.
        Arrays of a loan (`loan`) stay where they are, in its slot."""
        holders = self._holders(skip)
        if lay.size < MIN_BYTES or not holders or self.closed:
            self.stats["inline"] += 1
            return None
        ring = self._ring_for(lay.size)
        slot = ring.loaned_slot(lay)
        if slot is None:
            slot = self._take(ring, wait)
        arrays = None
        if slot is not None:
            arrays = ring.write(slot, self._stamp + 1, lay, holders)
        if arrays is None:
            self.stats["no_slot"] += 1
            return None
        self._stamp += 1
        self.stats["in_slots"] += 1
        desc = [HOST, ring.name, slot, self._stamp, [h.name for h in holders]]
        return frame_header({**lay.header, "arrays": arrays, "shm": desc})

    def _ring_for(self, size: int) -> _Ring:
        """The ring, replaced by a bigger one if `size` does not fit; retired rings go once
        every slot is released."""
        still = []
        for ring in self._retired:
            if ring.all_free():
                ring.close()
            else:
                still.append(ring)
        self._retired = still
        if self._ring is None or self._ring.slot_size < size:
            if self._ring is not None:
                self._retired.append(self._ring)
            self._ring = _Ring(*_ring_shape(size))
        return self._ring

    def _take(self, ring: _Ring, wait: bool) -> int | None:
        slot = ring.take()
        if slot is not None or not wait:
            return slot
        t0 = time.monotonic()
        while slot is None and not self.closed and time.monotonic() - t0 < SLOT_WAIT_S:
            time.sleep(_POLL_S)
            slot = ring.take()
        self.stats["waited_s"] += time.monotonic() - t0
        return slot

    def close(self) -> None:
        self.closed = True
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        for ring in [*self._retired, *([self._ring] if self._ring else [])]:
            ring.close()
        self._ring, self._retired = None, []


def _offer_in(mm: mmap.mmap) -> bytes:
    """The offer after a reader's cells, b"" if there is none or it does not fit."""
    at = _CELLS * 8
    if len(mm) < at + _OFFER.size:
        return b""
    (n,) = _OFFER.unpack_from(mm, at)
    end = at + _OFFER.size + n
    return bytes(mm[at + _OFFER.size : end]) if end <= len(mm) else b""


# --- the consumer's side ----------------------------------------------------------------
@dataclass
class _Mapped:
    mm: mmap.mmap
    slots: int
    slot_size: int
    base: int
    stamps: np.ndarray


def _map_ring(name: str) -> _Mapped:
    """A producer's ring, mapped read-only, its layout checked against its size."""
    mm = attach(name, PAGE)
    magic, version, slots, slot_size, base = _HEAD.unpack_from(mm, 0)
    if magic != _MAGIC or version != _VERSION:
        raise CodecError(f"shared-memory segment {name!r} is not a ring of this version")
    if not (0 < slots <= MAX_SLOTS and base >= PAGE and base + slots * slot_size <= len(mm)):
        raise CodecError(f"shared-memory segment {name!r}: its layout does not fit its size")
    stamps = np.frombuffer(mm, np.int64, count=slots, offset=_STAMPS_AT)
    return _Mapped(mm, slots, slot_size, base, stamps)


def _descriptor(desc: Any) -> tuple[str, int, int, list[str]]:
    """(segment, slot, stamp, holders) of a descriptor, refused if it is not one of this host."""
    try:
        host, name, slot, stamp, holders = desc
    except (TypeError, ValueError) as exc:
        raise CodecError(f"bad shared-memory descriptor {desc!r}") from exc
    if host != HOST:
        raise CodecError(
            f"shared-memory descriptor from host {host!r}, this is {HOST!r}: run the graph "
            "with shared_memory: false where its processes do not share a host"
        )
    if not (isinstance(slot, int) and isinstance(stamp, int) and isinstance(holders, list)):
        raise CodecError(f"bad shared-memory descriptor {desc!r}")
    return name, slot, stamp, holders


def _slot(ring: _Mapped, name: str, slot: int, stamp: int) -> np.ndarray:
    """The bytes of one slot, in place, if it holds `stamp`."""
    if not 0 <= slot < ring.slots:
        raise CodecError(f"slot {slot} is outside segment {name!r} of {ring.slots} slots")
    if ring.stamps[slot] != stamp:
        raise CodecError(f"slot {slot} of {name!r} no longer holds message {stamp}")
    return np.frombuffer(ring.mm, np.uint8, ring.slot_size, ring.base + slot * ring.slot_size)


def copy_body(desc: Any) -> np.ndarray:
    """A copy of the slot a descriptor names, for a reader the producer does not wait for (a
    tool tapping the link): refused if the slot was written again while it was copied."""
    name, slot, stamp, _ = _descriptor(desc)
    ring = _map_ring(name)
    try:
        body = _slot(ring, name, slot, stamp).copy()
        body.flags.writeable = False
        if ring.stamps[slot] != stamp:
            raise CodecError(f"slot {slot} of {name!r} was written again while it was read")
        return body
    finally:
        _close(ring.mm)


class SlotReader:
    """The shared-memory side of one input: its release cells and the rings it mapped.

    `offer`: bytes for the producer besides the cells (a doorbell, `runtime.doorbell`), read
    by it with them when it sees the announcement."""

    def __init__(self, session: zenoh.Session, key: str, offer: bytes = b"") -> None:
        self.name, self._mm = _create(PAGE)
        self._cells = np.frombuffer(self._mm, np.int64, count=_CELLS)
        self._cells[:] = -1
        if _CELLS * 8 + _OFFER.size + len(offer) > PAGE:
            raise ValueError(f"a reader's offer of {len(offer)} bytes does not fit its page")
        _OFFER.pack_into(self._mm, _CELLS * 8, len(offer))
        self._mm[_CELLS * 8 + _OFFER.size : _CELLS * 8 + _OFFER.size + len(offer)] = offer
        self._lock = threading.Lock()
        self._rings: dict[str, _Mapped] = {}
        self.held = 0
        self.in_place = 0  # messages whose arrays were read where the producer wrote them
        self.copied = 0  # ... and those copied out (past half the ring, or not waited for)
        self._token = session.liveliness().declare_token(f"{key}/@shm/{self.name}")

    def body(self, desc: Any) -> np.ndarray:
        """The arrays' bytes of a descriptor: in place, released when the last view of it is
        collected; a copy past half the ring, or when the producer did not wait for us."""
        name, slot, stamp, holders = _descriptor(desc)
        ring = self._ring(name)
        view = _slot(ring, name, slot, stamp)
        mine = self.name in holders
        if mine:
            self._cells[MAX_SLOTS + slot] = stamp
            self._cells[2 * MAX_SLOTS] = max(int(self._cells[2 * MAX_SLOTS]), stamp)
        if mine and self.held < ring.slots // 2:
            with self._lock:
                self.held += 1
            self.in_place += 1
            weakref.finalize(view, self._release, slot, stamp)
            return view
        body = view.copy()
        body.flags.writeable = False  # as every array received from the bus
        self.copied += 1
        if mine:
            self._release(slot, stamp, held=False)
        elif ring.stamps[slot] != stamp:
            raise CodecError(f"slot {slot} of {name!r} was written again while it was read")
        return body

    def _ring(self, name: str) -> _Mapped:
        ring = self._rings.get(name)
        if ring is None:
            ring = self._rings[name] = _map_ring(name)
        return ring

    def _release(self, slot: int, stamp: int, held: bool = True) -> None:
        with self._lock:
            if stamp > self._cells[slot]:
                self._cells[slot] = stamp
            self.held -= held

    def close(self) -> None:
        """Leave: the producer stops waiting for us; our segment goes."""
        with contextlib.suppress(zenoh.ZError):
            self._token.undeclare()
        unlink(self.name)
        for ring in self._rings.values():
            _close(ring.mm)
        self._rings.clear()
