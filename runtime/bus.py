"""The Zenoh bus: sessions, outlets (publishers) and inlets (subscribers with flow control).

Every link goes through Zenoh, also inside one process. Flow control is built from Zenoh's own
back-pressure: publishers use `CongestionControl.BLOCK`, and an inlet's callback runs in
Zenoh's receiving thread (`indirect=False`) and blocks while its bounded queue is full
(*lossless*), so the producer's `put` waits, across processes too. A *realtime* inlet never
blocks: it keeps the newest message(s) and counts each one it overwrites.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh

from rvdslam.runtime.codec import decode, encode, encode_control
from rvdslam.runtime.messages import Message

EOS = "eos"


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback endpoint on a port that is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def open_session(
    listen: list[str] = (), connect: list[str] = (), shm: bool = True
) -> zenoh.Session:
    """A peer session with multicast scouting off: endpoints are always explicit."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    return zenoh.open(conf)


def data_key(graph: str, node: str, port: str) -> str:
    return f"rvdslam/{graph}/{node}/{port}"


@dataclass
class Delivery:
    """One message taken from an inlet, with the runtime metadata it travelled with."""

    msg: Message
    meta: dict[str, Any]


class Outlet:
    """Publishes one output port; numbers messages per link so drops can be counted."""

    def __init__(self, session: zenoh.Session, key: str, compression: str = "none") -> None:
        self.key = key
        self.compression = compression
        self._pub = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA
        )
        self.sent = 0

    def send(self, msg: Message, capture_wall: float | None) -> None:
        meta = {"lseq": self.sent, "cap": capture_wall, "sent": time.time()}
        self._pub.put(encode(msg, meta, self.compression))
        self.sent += 1

    def send_eos(self) -> None:
        self._pub.put(encode_control(EOS, {"count": self.sent}))

    def matched(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def close(self) -> None:
        self._pub.undeclare()


@dataclass
class InletStats:
    received: int = 0  # taken by the node
    dropped: int = 0  # overwritten before the node took them (realtime only)
    emitted: int = 0  # what the producer says it sent (from sequence numbers / EOS)
    errors: int = 0  # undecodable payloads


class Inlet:
    """Subscribes to one producer port for one input of a node.

    lossless: bounded FIFO of `queue` messages; when it is full the Zenoh callback waits,
    which back-pressures the producer. realtime: only the newest `queue` messages are kept;
    every overwritten one is counted in `stats.dropped`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        mode: str,
        queue: int,
        wake: threading.Condition,
    ) -> None:
        self.key, self.mode, self.capacity = key, mode, max(1, queue)
        self.stats = InletStats()
        self.eos = False
        self.error: str | None = None
        self._items: deque[Delivery] = deque()
        self._wake = wake  # shared by all inlets of a node: notified on every arrival
        self._closed = False
        self._sub = session.declare_subscriber(
            key, zenoh.handlers.Callback(self._on_sample, indirect=False)
        )

    # --- Zenoh's thread -----------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg, header = decode(sample.payload.to_bytes())
        except Exception as exc:  # a bad payload must not kill Zenoh's thread
            with self._wake:
                self.stats.errors += 1
                self.error = f"{self.key}: {exc}"
                self._wake.notify_all()
            return
        meta = header.get("meta", {})
        with self._wake:
            if msg is None:
                if header.get("control") == EOS:
                    self.eos = True
                    self.stats.emitted = max(self.stats.emitted, int(meta.get("count", 0)))
                self._wake.notify_all()
                return
            self.stats.emitted = max(self.stats.emitted, int(meta.get("lseq", 0)) + 1)
            if self.mode == "lossless":
                while len(self._items) >= self.capacity and not self._closed:
                    self._wake.wait(0.1)
                if self._closed:
                    return
            elif len(self._items) >= self.capacity:
                self._items.popleft()
                self.stats.dropped += 1
            self._items.append(Delivery(msg, meta))
            self._wake.notify_all()

    # --- the node's thread (call with the shared condition held) ------------------------
    def pop(self) -> Delivery | None:
        if not self._items:
            return None
        item = self._items.popleft()
        self.stats.received += 1
        self._wake.notify_all()
        return item

    @property
    def depth(self) -> int:
        return len(self._items)

    @property
    def drained(self) -> bool:
        return self.eos and not self._items

    def close(self) -> None:
        """Stop accepting: releases a producer blocked on this inlet, then undeclares."""
        with self._wake:
            self._closed = True
            self._items.clear()
            self._wake.notify_all()
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()


@dataclass
class InletGroup:
    """All inlets of one node, sharing one condition so the node waits on any of them."""

    wake: threading.Condition = field(default_factory=threading.Condition)
    inlets: dict[str, Inlet] = field(default_factory=dict)

    def next(self, timeout: float) -> tuple[str, Delivery] | None:
        """The oldest waiting message of any input (by capture time), or None on timeout."""
        deadline = time.monotonic() + timeout
        with self.wake:
            while True:
                ready = [(port, i) for port, i in self.inlets.items() if i.depth]
                if ready:
                    port, inlet = min(ready, key=lambda pi: pi[1]._items[0].meta.get("sent") or 0.0)
                    item = inlet.pop()
                    assert item is not None
                    return port, item
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.all_drained:
                    return None
                self.wake.wait(remaining)

    @property
    def all_drained(self) -> bool:
        return all(i.drained for i in self.inlets.values())

    def close(self) -> None:
        for inlet in self.inlets.values():
            inlet.close()
