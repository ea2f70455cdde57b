"""Screening what arrives from other processes, so hostile or stray input never kills a node.

A remote sample is taken only if it decodes, carries the input's message type, comes from the
link's producer (the Zenoh id of the producer's data session, learnt from the run's
`run_info`), and its link sequence number is past the last one taken; an end of stream only
from the producer. Anything else is counted per kind (`rejected` per link in status and
summary.json), logged once per kind, and dropped: the node goes on.

A lossless input takes its messages in the producer's order: one that arrives ahead of the
next number (a copy that overtook the genuine one still in flight) is held until the numbers
before it come, then taken after them; a second copy of a number held or taken is rejected.
A number that never comes (it died in an outage the backlog's replay window did not cover) is
given up once more messages than the input's queue wait behind it, or at the producer's end
of stream: it is counted `lost`, and the stream goes on.

The producer check catches stray and misconfigured publishers (another run, a replay, a tool).
A deliberate forger can claim any source id; against them the defence is mutual TLS and
access control (`runtime.security`), which keep them off the link altogether.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from rvdslam.runtime.codec import build, message_class, parse
from rvdslam.runtime.messages import Message
from rvdslam.runtime.shm import copy_body

log = logging.getLogger("rvdslam")

EOS = "eos"
ANY = "*"  # accept every producer (benches and tools that publish by hand)
PRODUCER_WAIT_S = 10.0  # a sample may beat the executor learning who its producer is
KINDS = ("undecodable", "type", "foreign", "sequence")
Taken = tuple[Message | None, dict[str, Any]]  # a message and its header (None: end of stream)


def source_of(sample: zenoh.Sample) -> str | None:
    """The Zenoh id of the session that says it published `sample` (None if it says nothing)."""
    info = sample.source_info
    if info is None or info.source_id is None:
        return None
    return str(info.source_id.zid)


def says_end(sample: zenoh.Sample) -> bool:
    """Whether a sample says it is an end of stream (not screened: whoever sent it)."""
    try:
        return parse(sample.payload.to_bytes())[0].get("control") == EOS
    except Exception:  # a hostile header (nested past the recursion limit, ...) is no end
        return False


class Screen:
    """The checks of one input link; thread-safe (Zenoh may call from several threads).

    `check` waits for the producer to be named (`expect`), so it is called from the node's thread (a
    direct inlet) or once `named` is set: a callback in Zenoh's thread must not wait (it reads the
    rest of the link, and may accept and connect), so an inlet parks what comes earlier and takes it
    when `on_named` is called.

    `hold`: how many messages past a missing number wait for it (a lossless input's queue). After
    `check`, the caller takes what became `due` (the held run that follows, an end of stream held
    behind it). 0, for realtime and keep_last inputs: the newest is taken at once and what is older
    rejected - their links drop samples anyway, and waiting for one would delay the newest.
    Held samples are kept undecoded: a shared-memory descriptor is read only when it is taken, in
    order, so the producer never sees a later slot received before an earlier one (which frees it).
    """

    def __init__(self, key: str, accepts: type[Message] | None = None, hold: int = 0) -> None:
        self.key, self.accepts, self.hold = key, accepts, hold
        self.producer: str | None = None  # None: no remote producer, every sample is foreign
        self.rejected: dict[str, int] = {}
        self._known = threading.Event()
        self._lock = threading.RLock()
        self._last_seq = -1
        self._held: dict[int, tuple[dict[str, Any], memoryview]] = {}  # by sequence number
        self._end: int | None = None  # the producer's count, once its end of stream came
        self._held_end: dict[str, Any] | None = None  # that end, while messages are held
        self._logged: set[str] = set()
        # where an input with shared memory finds a descriptor's arrays (`runtime.shm`)
        self.body_of: Callable[[Any], np.ndarray] | None = None
        self.on_named: Callable[[], None] | None = None  # called once the producer is named

    def expect(self, producer: str | None) -> None:
        """Name the link's producer: a Zenoh id, ANY, or None (it is in this process)."""
        self.producer = producer
        self._known.set()
        if self.on_named is not None:
            self.on_named()

    @property
    def named(self) -> bool:
        """Whether `expect` was called: `check` then never waits."""
        return self._known.is_set()

    def wait_named(self) -> bool:
        """Wait for `expect`, as `check` does (a doorbell's caller: `runtime.doorbell`)."""
        return self._known.wait(PRODUCER_WAIT_S)

    def passes_source(self, source: str | None) -> bool:
        """Whether a sample from session `source` comes from the link's producer (once named)."""
        return self.producer == ANY or (self.producer is not None and source == self.producer)

    def check(self, sample: zenoh.Sample) -> Taken | None:
        """(message, header) of a sample to take now (message None: end of stream), or None
        (refused, or held: take what is `due` next)."""
        return self.check_payload(sample.payload.to_bytes(), source_of(sample))

    def check_payload(self, payload: bytes, source: str | None) -> Taken | None:
        """`check` of a payload from session `source` (a doorbell's: `runtime.doorbell`).

        Everything is checked on the header before the message is built, so a sample that is
        refused never maps or copies the arrays it names (shared memory: `runtime.shm`)."""
        try:
            header, body = parse(payload)
            cls = None if header.get("type") is None else message_class(header)
        except Exception as exc:  # whatever a payload does, it must not reach Zenoh's thread
            self._reject("undecodable", str(exc))
            return None
        if cls is None and header.get("control") != EOS:
            self._reject("undecodable", f"unknown control {header.get('control')!r}")
            return None
        if cls is not None and self.accepts is not None and not issubclass(cls, self.accepts):
            self._reject("type", f"a {cls.__name__}, not a {self.accepts.__name__}")
            return None
        self._known.wait(PRODUCER_WAIT_S)
        if not self.passes_source(source):
            self.reject_foreign(source)
            return None
        with self._lock:
            if cls is None:
                return self._ended(header)
            seq = self._in_sequence(header)
            if seq is None:
                return None
            if self.hold and self._end is None and seq > self._last_seq + 1:
                self._held[seq] = (header, body)
                return None
            self._last_seq = seq
            return self._built(header, body)

    def lseq_of(self, payload: bytes) -> int | None:
        """The link sequence number of a payload that decodes as a message of the input's
        type, else None; nothing is counted (the caller screens it then, `check`)."""
        try:
            header, _ = parse(payload)
            cls = None if header.get("type") is None else message_class(header)
        except Exception:  # as in `check_payload`: whatever a payload does
            return None
        if cls is None or (self.accepts is not None and not issubclass(cls, self.accepts)):
            return None
        meta = header.get("meta")
        seq = meta.get("lseq") if isinstance(meta, dict) else None
        return seq if isinstance(seq, int) else None

    def give_up(self) -> None:
        """The producer vanished without its end of stream: end the stream behind what is held,
        as a count-less end would, so `due` takes those in order (the numbers missing before
        them counted lost) and then the end."""
        with self._lock:
            if self._end is None:
                self._end = max(self._held, default=self._last_seq) + 1
                self._held_end = {"control": EOS, "meta": {}}

    def due(self) -> Taken | None:
        """The next held message to take now, in order, or the end of stream held behind them;
        None while the held wait for a missing number. Call after `check` until None."""
        with self._lock:
            while self._held:
                seq = min(self._held)
                header, body = self._held.pop(seq)
                if self._end is not None and seq >= self._end:
                    self._reject("sequence", f"number {seq} past the end at {self._end}")
                    continue
                gap = seq > self._last_seq + 1
                if gap and self._end is None and len(self._held) < self.hold:
                    self._held[seq] = (header, body)  # waits for the missing number
                    return None
                self._last_seq = seq  # a gap given up: what never came is counted lost
                taken = self._built(header, body)
                if taken is not None:
                    return taken
            end, self._held_end = self._held_end, None
            return None if end is None else (None, end)

    def _ended(self, header: dict[str, Any]) -> Taken | None:
        """The producer's end of stream: now, or behind the messages held (call locked)."""
        meta = header.get("meta")
        count = meta.get("count") if isinstance(meta, dict) else None
        # no count (a bench's hand-made end): all that is held was sent
        self._end = count if isinstance(count, int) else max(self._held, default=self._last_seq) + 1
        if not self._held:
            return None, header
        self._held_end = header
        return None

    def _in_sequence(self, header: dict[str, Any]) -> int | None:
        """A message's link sequence number if it is new: past the last one taken and not held
        (call locked); a replay after an outage is dropped without a count."""
        meta = header.get("meta")
        seq = meta.get("lseq") if isinstance(meta, dict) else None
        if not isinstance(seq, int):
            self._reject("sequence", f"number {seq!r} after {self._last_seq}")
            return None
        seen = seq <= self._last_seq or seq in self._held
        if seen and _replayed(header):
            return None  # sent again after an outage (runtime.backlog): already taken or held
        if seen:
            self._reject("sequence", f"number {seq} after {self._last_seq}")
            return None
        return seq

    def _built(self, header: dict[str, Any], body: memoryview) -> Taken | None:
        try:
            return build(header, self._body(header, body)), header
        except Exception as exc:
            self._reject("undecodable", str(exc))
            return None

    def _body(self, header: dict[str, Any], body: memoryview) -> memoryview | np.ndarray:
        """Where the arrays are: after the header, or in a producer's shared memory."""
        if "shm" not in header:
            return body
        if self.body_of is not None:
            return self.body_of(header["shm"])
        return copy_body(header["shm"])

    def reject_foreign(self, source: str | None, count: int = 1) -> None:
        """Count `count` samples of session `source` as foreign."""
        self._reject("foreign", f"from session {source or '(unnamed)'}", count)

    def _reject(self, kind: str, detail: str, count: int = 1) -> None:
        with self._lock:
            self.rejected[kind] = self.rejected.get(kind, 0) + count
            first = kind not in self._logged
            self._logged.add(kind)
        if first:
            log.warning(
                "input %s: rejected a message (%s: %s); further ones of this kind are counted, "
                "not logged",
                self.key,
                kind,
                detail,
            )
        return None

    @property
    def total(self) -> int:
        return sum(self.rejected.values())


def _replayed(header: dict[str, Any]) -> bool:
    """Whether a message is marked as sent again after an outage (`runtime.backlog`)."""
    meta = header.get("meta")
    return isinstance(meta, dict) and meta.get("replay") is True
