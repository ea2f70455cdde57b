"""Screening what arrives from other processes, so hostile or stray input never kills a node.

A remote sample is taken only if it decodes, carries the input's message type, comes from the
link's producer (the Zenoh id of the producer's data session, learnt from the run's
`run_info`), and its link sequence number is past the last one taken; an end of stream only
from the producer. Anything else is counted per kind (`rejected` per link in status and
summary.json), logged once per kind, and dropped: the node goes on.

The producer check catches stray and misconfigured publishers (another run, a replay, a tool).
A deliberate forger can claim any source id; against them the defence is mutual TLS and
access control (`runtime.security`), which keep them off the link altogether.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import zenoh

from rvdslam.runtime.codec import decode
from rvdslam.runtime.messages import Message

log = logging.getLogger("rvdslam")

EOS = "eos"
ANY = "*"  # accept every producer (benches and tools that publish by hand)
PRODUCER_WAIT_S = 10.0  # a sample may beat the executor learning who its producer is
KINDS = ("undecodable", "type", "foreign", "sequence")


def source_of(sample: zenoh.Sample) -> str | None:
    """The Zenoh id of the session that says it published `sample` (None if it says nothing)."""
    info = sample.source_info
    if info is None or info.source_id is None:
        return None
    return str(info.source_id.zid)


class Screen:
    """The checks of one input link; thread-safe (Zenoh may call from several threads)."""

    def __init__(self, key: str, accepts: type[Message] | None = None) -> None:
        self.key, self.accepts = key, accepts
        self.producer: str | None = None  # None: no remote producer, every sample is foreign
        self.rejected: dict[str, int] = {}
        self._known = threading.Event()
        self._lock = threading.RLock()
        self._last_seq = -1
        self._logged: set[str] = set()

    def expect(self, producer: str | None) -> None:
        """Name the link's producer: a Zenoh id, ANY, or None (it is in this process)."""
        self.producer = producer
        self._known.set()

    def check(self, sample: zenoh.Sample) -> tuple[Message | None, dict[str, Any]] | None:
        """(message, header) of a sample to take (message None: end of stream), or None."""
        try:
            msg, header = decode(sample.payload.to_bytes())
        except Exception as exc:  # whatever a payload does, it must not reach Zenoh's thread
            self._reject("undecodable", str(exc))
            return None
        if msg is None and header.get("control") != EOS:
            self._reject("undecodable", f"unknown control {header.get('control')!r}")
            return None
        if msg is not None and self.accepts is not None and not isinstance(msg, self.accepts):
            self._reject("type", f"a {type(msg).__name__}, not a {self.accepts.__name__}")
            return None
        self._known.wait(PRODUCER_WAIT_S)
        source = source_of(sample)
        if self.producer != ANY and (self.producer is None or source != self.producer):
            self._reject("foreign", f"from session {source or '(unnamed)'}")
            return None
        if msg is None:
            return msg, header
        seq = header.get("meta", {}).get("lseq")
        with self._lock:
            if isinstance(seq, int) and seq <= self._last_seq and _replayed(header):
                return None  # sent again after an outage (runtime.backlog): already taken
            if not isinstance(seq, int) or seq <= self._last_seq:
                self._reject("sequence", f"number {seq!r} after {self._last_seq}")
                return None
            self._last_seq = seq
        return msg, header

    def _reject(self, kind: str, detail: str) -> None:
        with self._lock:
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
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
