"""The bus: sessions, outlets (publishers) and inlets (subscribers with flow control).

Every output is a Zenoh publication, so any topic can be tapped from another process or
machine. Consumers in the same process get the message object itself (its arrays frozen
read-only), which spares the serialisation and two copies per hop; remote consumers get it
through Zenoh, and those in other processes of this host find its large arrays in shared
memory (`runtime.shm`: written once, read in place). Flow control is the same either way: a
*lossless* inlet has a bounded queue and its producer waits while it is full - locally in
`deliver`, remotely because publishers use `CongestionControl.BLOCK` and the subscriber
callback runs in Zenoh's receiving thread (`indirect=False`), for shared memory because
a slot is reused only once its readers released it, and on a doorbell (`runtime.doorbell`)
because at most `queue` messages are in flight on it - so back-pressure reaches across
processes. A *realtime* inlet never
blocks: it keeps the newest message(s) and counts each one it overwrites.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from rvdslam.runtime.backlog import Backlog
from rvdslam.runtime.codec import NONE, Compression, encode_control, layout
from rvdslam.runtime.doorbell import Doorbell, Ringers
from rvdslam.runtime.messages import Message
from rvdslam.runtime.screen import ANY, EOS, Screen, Taken, says_end, source_of
from rvdslam.runtime.shm import SlotReader, SlotWriter
from rvdslam.runtime.shm import available as shm_available

log = logging.getLogger("rvdslam")
_SHM_SESSIONS: set[str] = set()  # Zenoh ids of the sessions opened with shared memory


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback endpoint on a port that is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def open_session(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    shm: bool = True,
    security: Mapping[str, Any] | None = None,
    slots: bool = True,
) -> zenoh.Session:
    """A peer session with multicast scouting off: endpoints are always explicit.

    `shm`: large messages to other processes of this host travel in shared memory - ours
    (`runtime.shm`: arrays written once, read in place; `slots` False leaves it out, a bench's
    comparison) and Zenoh's (for what goes as bytes).

    `security` holds further Zenoh config entries (path -> value), e.g. TLS files and
    `access_control` from `runtime.security`.
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    for path, value in (security or {}).items():
        conf.insert_json5(path, json.dumps(value))
    session = zenoh.open(conf)
    if shm and slots and shm_available():
        _SHM_SESSIONS.add(str(session.zid()))
    return session


def uses_shm(session: zenoh.Session) -> bool:
    """Whether links of this session to other processes of the host use shared memory."""
    return str(session.zid()) in _SHM_SESSIONS


@dataclass
class Delivery:
    """One message taken from an inlet, with the runtime metadata it travelled with."""

    msg: Message
    meta: dict[str, Any]
    rung: bool = False  # came on a doorbell: in flight until the node takes it


class LocalRouter:
    """The inlets of this process by key, for direct in-process delivery."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._inlets: dict[str, list[Inlet]] = {}

    def add(self, inlet: Inlet) -> None:
        with self._lock:
            self._inlets.setdefault(inlet.key, []).append(inlet)

    def remove(self, inlet: Inlet) -> None:
        with self._lock:
            if inlet in self._inlets.get(inlet.key, []):
                self._inlets[inlet.key].remove(inlet)

    def inlets(self, key: str) -> list[Inlet]:
        with self._lock:
            return list(self._inlets.get(key, ()))


LOCAL = LocalRouter()


def freeze(msg: Message) -> Message:
    """Make a message's arrays read-only: it is shared with every local consumer."""
    for value in vars(msg).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return msg


class Outlet:
    """Publishes one output port; numbers messages per link so drops can be counted.

    `realtime`: every remote consumer keeps the newest only, so when the link is saturated
    (a radio link) Zenoh drops samples rather than blocking the producer, and they go at a
    lower priority than lossless outputs (poses, status), which overtake them.

    Large messages to consumers in other processes of this host are written once into a
    ring of shared memory and only a descriptor travels (`runtime.shm`); the ring's slots
    are reused only once those consumers release them, so lossless and realtime mean the same
    as over bytes. `express` publishers gained nothing at 30 Hz (p50 1.78-3.28 ms against
    1.73-1.80 batched for 1 MB bytes payloads, p99 worse in each of three rounds) and held a
    radio link's camera at 20 Hz instead of 30 (tests/test_link_radio.py).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        compression: Compression = NONE,
        realtime: bool = False,
    ) -> None:
        self.key = key
        self.compression = compression
        self._session = session
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP
            if realtime
            else zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA_LOW if realtime else zenoh.Priority.DATA,
            allowed_destination=zenoh.Locality.REMOTE,  # local consumers are served directly
        )
        self.realtime = realtime
        self._id = self._pub.id
        # asking Zenoh costs 0.1 ms a message (measured at 30 Hz): it tells us instead
        self._matching = False
        self._listener = self._pub.declare_matching_listener(
            zenoh.handlers.Callback(self._on_matching, indirect=False)  # no thread of its own
        )
        self._matching = bool(self._pub.matching_status.matching)
        self.sent = 0
        self.backlog: Backlog | None = None  # set for a lossless link that may go down
        self.slots = SlotWriter(session, key) if uses_shm(session) else None
        # direct inlets of this host's other processes: their messages go on their doorbells
        self.bells = Ringers(key, self.slots.offers) if self.slots and not realtime else None

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self._matching = bool(status.matching)

    def _put(self, payload: bytes) -> None:
        # names this publisher as the source: consumers take data from their producer only
        self._pub.put(payload, source_info=zenoh.SourceInfo(self._id, self.sent))

    def send(self, msg: Message, capture_wall: float | None) -> None:
        meta = {"lseq": self.sent, "cap": capture_wall, "sent": time.time()}
        freeze(msg)
        for inlet in LOCAL.inlets(self.key):
            inlet.deliver(msg, meta)
        if self.backlog is not None:
            self.backlog.send(msg, meta)
        elif self.matched():  # encode only when someone remote listens
            self.publish(msg, meta)
        self.sent += 1

    def _local_readers(self) -> frozenset[str]:
        """The shared-memory readers of this process's inlets: they get the message itself."""
        return frozenset(i.reader.name for i in LOCAL.inlets(self.key) if i.reader)

    def lend(self, **arrays: tuple[tuple[int, ...], Any]) -> dict[str, np.ndarray] | None:
        """Arrays (name=(shape, dtype)) for the next message, to fill and then `send`, in a
        slot of shared memory - so the send copies nothing - when a consumer of another
        process of this host reads them there and a slot is free; else None."""
        if self.slots is None or self.compression != NONE or not self.matched():
            return None
        return self.slots.loan(arrays, skip=self._local_readers())

    def loan(self, **arrays: tuple[tuple[int, ...], Any]) -> dict[str, np.ndarray]:
        """`lend`, or plain (uninitialised) arrays when nothing is lent."""
        lent = self.lend(**arrays)
        return lent or {k: np.empty(shape, dtype) for k, (shape, dtype) in arrays.items()}

    def publish(self, msg: Message, meta: dict[str, Any]) -> None:
        """Put one message on the wire for the consumers in other processes: its arrays in
        shared memory for those of this host that announced themselves, else inline."""
        lay = layout(msg, meta, self.compression)
        payload = None
        if self.slots is not None:
            skip = self._local_readers()
            payload = self.slots.payload(lay, wait=not self.realtime, skip=skip)
        payload = payload if payload is not None else lay.joined()
        # not where a backlog keeps messages for another machine: they wait there, unmatched
        bells = self.bells if self.backlog is None else None
        new = bells is not None and bells.connect(meta["lseq"])
        if new:  # over Zenoh first, to the new doorbell's reader too: it leaves Zenoh then
            self._put(payload)
        if bells:
            bells.ring(payload)  # first: a reader woken by its doorbell is woken soonest
        if self._matching and not new:
            self._put(payload)

    def send_eos(self) -> None:
        if self.backlog is not None:  # what waited for the link goes before the end of stream
            self.backlog.drain()
        for inlet in LOCAL.inlets(self.key):
            inlet.deliver_eos(self.sent)
        eos = encode_control(EOS, {"count": self.sent})
        if self.bells is not None:
            self.bells.ring(eos)
        # never dropped, even on a realtime link: without it the consumer would wait forever
        self._session.put(
            self.key,
            eos,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA,
            allowed_destination=zenoh.Locality.REMOTE,
            source_info=zenoh.SourceInfo(self._id, self.sent),
        )

    def matched(self) -> bool:
        """Whether a consumer in another process is subscribed or has its doorbell rung."""
        return self._matching or bool(self.bells)

    def close(self) -> None:
        """Give the shared-memory ring back (it also goes when the process ends)."""
        if self.bells is not None:
            self.bells.close()
        if self.slots is not None:
            self.slots.close()


@dataclass
class InletStats:
    received: int = 0  # taken by the node
    dropped: int = 0  # overwritten before the node took them (realtime only)
    emitted: int = 0  # what the producer says it sent (from sequence numbers / EOS)


POKE = b"poke"  # the attachment of an empty sample that wakes a direct inlet's reader
# lossless samples parked before their producer is named; more wait. Producers start their
# sources only once every process of the run is up (`runtime.executor`), so this is a bound
# for a stray flood, not for a run's own start-up
PARK_LIMIT = 256


class Inlet:
    """Subscribes to one producer port for one input of a node.

    lossless: bounded FIFO of `queue` messages; when it is full the Zenoh callback waits,
    which back-pressures the producer. realtime, keep_last: only the newest `queue` are kept;
    every overwritten one is counted in `stats.dropped`. Remote samples pass `screen` first
    (producer, type, sequence): what fails is counted there, never delivered; a lossless input's
    sample that arrives ahead of the next number waits there (up to `queue` of them) and is
    taken in the producer's order. The callback never waits for the producer to be named
    (Zenoh's thread reads the rest of the link, and with its runtimes handed over, accepts and
    connects too): what comes earlier is parked, in order (realtime: the newest `queue`, the
    others counted), and taken by a thread of its own once it is named.

    `direct` (a lossless input fed from another process, the only input of its node): the
    samples wait in Zenoh's own bounded FIFO, which blocks Zenoh's thread when full as the
    callback does, and the node's thread takes them from it (`wait`): no Python callback in
    Zenoh's thread and no hand-off between threads. Its session wakes that thread with an
    empty sample of its own (`poke`) when a command or a vanished producer needs it. With
    shared memory it also offers a doorbell (`runtime.doorbell`): once its producer rang it,
    the input takes what came over Zenoh before the first message rung and leaves Zenoh; the
    node's thread then waits in the doorbell, which the producer's thread writes to.
    """

    def __init__(
        self,
        session: zenoh.Session | None,
        key: str,
        mode: str,
        queue: int,
        wake: threading.Condition,
        *,
        ends_stream: bool = True,
        accepts: type[Message] | None = None,
        direct: bool = False,
        doorbell: bool = True,
    ) -> None:
        self.key, self.mode, self.capacity = key, mode, max(1, queue)
        self.ends_stream = ends_stream  # False: an auxiliary feed that never ends (telemetry)
        self.stats = InletStats()
        self.eos = False
        self.screen = Screen(key, accepts, hold=self.capacity if mode == "lossless" else 0)
        self._items: deque[Delivery] = deque()
        self._wake = wake  # shared by all inlets of a node: notified on every arrival
        self._closed = False
        self._parked: deque[zenoh.Sample] = deque()  # came before the producer was named
        self._pushed_out: dict[str | None, int] = {}  # parked realtime samples, by source
        self._releasing = False  # parked samples are being taken: newer ones park behind them
        self._park = threading.Condition()
        self._releaser: threading.Thread | None = None  # takes what was parked (`_release`)
        # one thread at a time takes remote samples (Zenoh calls from one thread per link): a
        # number taken is queued before the next one is screened, so they queue in order
        self._taking = threading.Lock()
        self._sub: Any = None
        self._session = session
        self.direct = direct and mode == "lossless" and session is not None
        self._in_recv = False  # the node's thread is blocked in Zenoh's FIFO (direct)
        self._recv_lock = threading.Lock()  # no call into the subscriber races its undeclare
        self.reader: SlotReader | None = None
        self.bell: Doorbell | None = None
        self.producer_pid: int | None = None  # the only process that may ring (run_info)
        self._handed_over = False  # Zenoh brought the producer's last message before the bell
        self._on_bell = False  # ... and the input left Zenoh: it reads the doorbell only
        self._rung_out = 0  # the doorbell's messages that left the input (`Doorbell.consumed`)
        if self.direct and session is not None:  # its own session's pokes reach it: origin any
            # one sample in Zenoh's FIFO, the rest in the queue (`_drain`): queue + 1 held, as
            # with the callback, which holds one more while it waits for room (the screen may
            # hold up to `queue` more, ahead of a missing number; on a doorbell those are
            # credited, so there too: 2 * queue + 1 at most, `runtime.doorbell`)
            self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(1))
        elif session is not None:  # None: fed by its owner through `deliver` only
            self.screen.on_named = self._release
            self._sub = session.declare_subscriber(
                key,
                zenoh.handlers.Callback(self._on_sample, indirect=False),
                allowed_origin=zenoh.Locality.REMOTE,
            )
        if session is not None:
            if uses_shm(session):  # announced after subscribing: it then sees every descriptor
                if self.direct and doorbell:  # False: a bench's comparison
                    self.bell = _doorbell(key, self.capacity)
                offer = self.bell.offer if self.bell is not None else b""
                self.reader = SlotReader(session, key, offer)
                self.screen.body_of = self.reader.body
            LOCAL.add(self)

    # --- producers' threads (Zenoh's receiving thread for remote ones) -----------------
    def _accept(self, sample: zenoh.Sample) -> Delivery | None:
        """The message of a remote sample that passes the screen, else the next one due in
        the screen (`_due`); a poke is nothing."""
        if sample.attachment is not None and sample.attachment.to_bytes() == POKE:
            return None
        return self._admit(self.screen.check(sample)) or self._due()

    def _due(self) -> Delivery | None:
        """The next message the screen held that is due now (an end of stream ends the input)."""
        while (taken := self.screen.due()) is not None:
            item = self._admit(taken)
            if item is not None:
                return item
        return None

    def _admit(self, taken: Taken | None) -> Delivery | None:
        """What the screen passed, as a delivery; an end of stream ends the input instead."""
        if taken is None:
            return None
        msg, header = taken
        raw = header.get("meta")
        meta: dict[str, Any] = raw if isinstance(raw, dict) else {}
        if msg is None:
            count = meta.get("count")
            self.deliver_eos(count if isinstance(count, int) else 0)
            return None
        return Delivery(msg, meta)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._park:  # behind what is parked, until it is all taken
            if self.screen.named and self.mode == "lossless":
                # wait, as for room in a full queue: parking more would hold up to
                # PARK_LIMIT messages more than `queue` behind a slow consumer
                while (self._releasing or self._parked) and not self._closed:
                    self._park.wait(0.1)
            elif not self.screen.named or self._releasing or self._parked:
                self._park_sample(sample)
                return
        self._take(sample)

    def _take(self, sample: zenoh.Sample) -> None:
        with self._taking:
            item = self._accept(sample)
            while item is not None:
                self.deliver(item.msg, item.meta)
                item = self._due()

    def _park_sample(self, sample: zenoh.Sample) -> None:
        """Keep a sample until the producer is named (call with `_park` held)."""
        if self.mode != "lossless" and says_end(sample):
            # a session ends its stream once: a second end from it is a replay or a forgery
            # (parked, ends that are never pushed out would fill the park to PARK_LIMIT)
            source = source_of(sample)
            if any(source_of(s) == source and says_end(s) for s in self._parked):
                self._pushed_out[source] = self._pushed_out.get(source, 0) + 1
                return
        if self.mode != "lossless" and len(self._parked) >= self.capacity:
            # the oldest message goes, never an end of stream (it may overtake the last
            # messages: it goes at a higher priority); counted once we know whose it was
            old = next((s for s in self._parked if not says_end(s)), None)
            if old is not None:
                self._parked.remove(old)
                source = source_of(old)
                self._pushed_out[source] = self._pushed_out.get(source, 0) + 1
        while len(self._parked) >= PARK_LIMIT and not self._closed:
            self._park.wait(0.1)
        if not self._closed:
            self._parked.append(sample)

    def _release(self) -> None:
        """The producer is named: take what was parked, in a thread of its own (a lossless
        `deliver` waits for room, and the executor names producers before nodes start)."""
        with self._park:
            if self._releasing or not (self._parked or self._pushed_out):
                return
            self._releasing = True
        self._releaser = threading.Thread(target=self._take_parked, name="parked", daemon=True)
        self._releaser.start()

    def _take_parked(self) -> None:
        while True:
            with self._park:
                pushed_out, self._pushed_out = self._pushed_out, {}
                sample = self._parked.popleft() if self._parked else None
                self._releasing = sample is not None
                self._park.notify_all()
            for source, n in pushed_out.items():
                if self.screen.passes_source(source):
                    with self._wake:
                        self.stats.dropped += n
                else:
                    self.screen.reject_foreign(source, n)
            if sample is None or self._closed:
                return
            self._take(sample)

    def deliver(self, msg: Message, meta: dict[str, Any]) -> None:
        """Queue one message; in lossless mode wait while the queue is full."""
        with self._wake:
            if self._closed:  # a parked sample taken while the inlet closed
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

    def end_forced(self) -> None:
        """The producer vanished without its end of stream (the executor): give up the gaps
        the screen holds messages behind, queue those in order and end, as its end of stream
        would; the numbers that never came are counted lost (`lost`)."""
        with self._wake:
            self.screen.give_up()
            while (item := self._due()) is not None:
                self._queue(item)
            self.eos = True
            self._wake.notify_all()

    def deliver_eos(self, count: int) -> None:
        with self._wake:
            self.eos = True
            self.stats.emitted = max(self.stats.emitted, count)
            self._wake.notify_all()

    @property
    def lost(self) -> int:
        """Messages the producer sent that never arrived (dropped by a saturated link)."""
        s = self.stats
        return max(0, s.emitted - s.received - s.dropped - len(self._items))

    # --- the node's thread (call with the shared condition held) ------------------------
    def pop(self) -> Delivery | None:
        if self.direct:
            self._drain()
        if not self._items:
            return None
        item = self._items.popleft()
        self.stats.received += 1
        self._taken(item)
        self._wake.notify_all()
        return item

    def wait(self) -> Delivery | None:
        """The next message of a direct inlet (call without the shared condition held): what
        was drained from Zenoh's FIFO, else blocking in it; None after an end of stream, a
        poke, or `close`."""
        with self._wake:
            if not self._items and not self._closed:  # what the screen held, now due
                self._queue(self._due())
            if self._items or self._closed or self.eos:
                return None if self._closed else self.pop()
        if self._on_bell:
            return self._from_bell()
        with self._recv_lock:
            if self._closed:
                return None
            self._in_recv = True
        try:
            sample = self._sub.recv()
        except (zenoh.ZError, RuntimeError):
            return None
        finally:
            self._in_recv = False
        item = self._from_fifo(sample)
        if item is not None:
            self.stats.emitted = max(self.stats.emitted, int(item.meta.get("lseq", 0)) + 1)
            self.stats.received += 1
        self._drain()
        if item is None and self._on_bell:  # handed over: the message is on the doorbell
            return self.wait()
        return item

    def _drain(self) -> None:
        """Move what waits in Zenoh's FIFO (one sample) into the queue, up to its capacity: the
        queue and its depth are then as with a callback, and Zenoh's thread goes on (or what
        waits in the doorbell)."""
        with self._wake, self._recv_lock:
            if self._on_bell:
                self._drain_bell()
                return
            while len(self._items) < self.capacity and not self._closed:
                if self._handed_over:
                    self._leave_zenoh()
                    return
                item = self._due()
                if item is None:
                    sample = self._sub.try_recv()
                    if sample is None:
                        return
                    item = self._from_fifo(sample)
                self._queue(item)
            if self._handed_over:
                self._leave_zenoh()

    def _queue(self, item: Delivery | None) -> None:
        """Queue a message taken by the node's thread (direct), or given up at a forced end
        (`end_forced`), without waiting for room (call with `_wake` held)."""
        if item is not None:
            self.stats.emitted = max(self.stats.emitted, int(item.meta.get("lseq", 0)) + 1)
            self._items.append(item)

    # --- a doorbell (direct inlets with shared memory; the node's thread) ----------------
    def _rung_from(self) -> int | None:
        """The link sequence number the producer rings the doorbell from, once it rang."""
        bell = self.bell
        if bell is None:
            return None
        if bell.first is None:
            refused = bell.answer(self._may_ring)
            if self.producer_pid is not None:  # else unknown: not taken, not a forgery either
                for pid in refused:
                    self.screen.reject_foreign(f"process {pid} (rang the doorbell)")
        return bell.first

    def _may_ring(self, pid: int) -> bool:
        """Whether process `pid` is the link's producer: known once it is named (a ring that
        comes earlier waits for that, as a sample does in the screen)."""
        self.screen.wait_named()
        return self.screen.producer == ANY or (
            self.producer_pid is not None and pid == self.producer_pid
        )

    def _from_fifo(self, sample: zenoh.Sample) -> Delivery | None:
        """A sample of Zenoh's FIFO. Once the producer rang, Zenoh brings copies of what it
        sends to the doorbell until this input leaves it: that is done at the producer's
        first sample from the one before the doorbell's first on (Zenoh keeps a producer's
        order), which is taken only if it is not on the doorbell. Its number is the one its
        header carries, once it decodes as the input's type: a stray or forged sample that
        only claims the producer's id and a Zenoh sequence number does not end the hand-over
        (it would lose the genuine ones still in flight); the screen then counts it."""
        first = self._rung_from()
        info = sample.source_info
        sn = info.source_sn if info is not None else None
        if (
            first is not None
            and isinstance(sn, int)
            and sn >= first - 1  # cheap: only these are decoded twice
            and sample.attachment is None  # not a poke
            and self.screen.passes_source(source_of(sample))
        ):
            lseq = self.screen.lseq_of(sample.payload.to_bytes())
            if lseq is not None and lseq >= first - 1:
                self._handed_over = True
                if lseq >= first:
                    return None
        return self._accept(sample)

    def _leave_zenoh(self) -> None:
        """Undeclare Zenoh's FIFO (call with `_recv_lock` held): the doorbell brings the rest."""
        sub, self._sub = self._sub, None
        if sub is not None:  # None: `close` took it
            with contextlib.suppress(zenoh.ZError, RuntimeError):
                sub.undeclare()
        self._on_bell = True

    def _from_bell(self) -> Delivery | None:
        """The next message, waiting in the doorbell for it (nothing is queued)."""
        assert self.bell is not None
        payload = self.bell.recv()
        if payload is None:
            return None
        with self._wake:
            item = self._rung(payload)
            if item is not None:
                self.stats.emitted = max(self.stats.emitted, int(item.meta.get("lseq", 0)) + 1)
                self.stats.received += 1
                self._taken(item)
            self._drain_bell()
        return item

    def _rung(self, payload: bytes) -> Delivery | None:
        """The message of a doorbell's payload, in flight until the node takes it; else what
        the screen holds that is due now (`_due`: no longer in flight, it left the socket)."""
        item = self._admit(self.screen.check_payload(payload, self.screen.producer))
        if item is None:  # refused, held by the screen, or an end of stream
            self._rung_left()
            return self._due()
        item.rung = True
        return item

    def _drain_bell(self) -> None:
        """Queue what is in the doorbell now, up to the queue's capacity (call with `_wake`
        held): the queue's depth says what waits, as with Zenoh's FIFO. What it holds stays in
        flight until the node takes it, so the socket and the queue hold `queue` together (the
        screen's held ones are no longer in flight: `runtime.doorbell`)."""
        assert self.bell is not None
        while len(self._items) < self.capacity and not self._closed:
            item = self._due()
            if item is None:
                payload = self.bell.recv(block=False)
                if payload is None:
                    return
                item = self._rung(payload)
            self._queue(item)

    def _taken(self, item: Delivery) -> None:
        """The node took `item`: if it came on the doorbell, it is no longer in flight."""
        if item.rung:
            self._rung_left()

    def _rung_left(self) -> None:
        self._rung_out += 1
        assert self.bell is not None
        self.bell.consumed(self._rung_out)

    def poke(self) -> None:
        """Wake the node's thread if it is blocked in Zenoh's FIFO (direct inlets), from a
        thread of its own: a put into a full FIFO would wait for the node; and in the doorbell
        (always: a spare poke only makes its next wait return at once)."""
        if self.bell is not None:
            self.bell.poke()
        if self.direct and self._in_recv and not self._closed:
            self._poke_soon()

    def _poke_soon(self) -> None:
        threading.Thread(target=self._put_poke, name="poke", daemon=True).start()

    def _put_poke(self) -> None:
        if self._session is None:
            return
        with contextlib.suppress(zenoh.ZError):
            self._session.put(
                self.key, b"", attachment=POKE, allowed_destination=zenoh.Locality.SESSION_LOCAL
            )

    @property
    def depth(self) -> int:
        return len(self._items)

    @property
    def drained(self) -> bool:
        return self.eos and not self._items

    def close(self) -> None:
        """Stop accepting: releases a producer blocked on this inlet, then undeclares."""
        LOCAL.remove(self)
        with self._wake:
            self._closed = True
            self._items.clear()
            self._wake.notify_all()
        with self._park:
            self._parked.clear()
            self._park.notify_all()
        if self._releaser is not None:  # it stops at its next sample (its `deliver` returns)
            self._releaser.join(timeout=1.0)
        with self._recv_lock:
            waiting = self._in_recv
        if waiting:  # out of Zenoh's FIFO first: it cannot be undeclared under a reader
            self._poke_soon()
            deadline = time.monotonic() + 1.0
            while self._in_recv and time.monotonic() < deadline:
                time.sleep(0.001)
        with self._recv_lock:  # closed: the node's thread no longer touches it
            sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError, RuntimeError):
                sub.undeclare()
        if self.bell is not None:
            self.bell.close()
        if self.reader is not None:
            self.reader.close()


def _doorbell(key: str, queue: int) -> Doorbell | None:
    """A doorbell for a direct inlet, or None (then Zenoh brings everything) where this host
    has no room for its socket."""
    try:
        return Doorbell(key, queue)
    except OSError as exc:  # a temporary directory whose path is too long for a Unix socket
        log.warning("input %s: no doorbell (%s); its messages come over Zenoh", key, exc)
        return None


@dataclass
class InletGroup:
    """All inlets of one node, sharing one condition so the node waits on any of them."""

    wake: threading.Condition = field(default_factory=threading.Condition)
    inlets: dict[str, Inlet] = field(default_factory=dict)

    def next(self, timeout: float) -> tuple[str, Delivery] | None:
        """The oldest waiting message of any input (by capture time), or None on timeout (a
        direct inlet, the only one, waits until a message, a poke or its end)."""
        if len(self.inlets) == 1:
            port, inlet = next(iter(self.inlets.items()))
            if inlet.direct:
                item = inlet.wait()
                return None if item is None else (port, item)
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
        return all(i.drained for i in self.inlets.values() if i.ends_stream)

    def poke(self) -> None:
        """Wake the node's thread, wherever it waits for a message (call without `wake` held)."""
        with self.wake:
            self.wake.notify_all()
        for inlet in self.inlets.values():
            inlet.poke()

    def close(self) -> None:
        for inlet in self.inlets.values():
            inlet.close()
