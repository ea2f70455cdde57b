"""A same-host doorbell: a lossless link's messages written by the producer's thread straight
to the consumer node's thread, on a Unix socket.

Over Zenoh a hop between two Python processes of one host wakes the producer's transmitting
thread and the consumer's receiving thread between the two Python threads (docs/results.md). A
direct inlet (the only input of a node, lossless, fed from another process of this host with
shared memory on) offers a doorbell next to its shared-memory announcement (`runtime.shm`'s
reader cells): the producer connects, says from which link sequence number on it rings, and
sends every message of the link there, in order, the end of stream too; the node's thread
waits in the socket (`poll`, the GIL released). Measured before it was built (two fresh
processes, 400-byte descriptors at 30 Hz, 6 interleaved rounds of 300, load 0.8-2.2): p50
0.18 ms against 0.45 for Zenoh's put into a FIFO the consumer's thread reads, CPU of both
processes 0.41 against 0.67 ms a frame.

Who may ring: the socket lies in a private directory (0700) and the consumer takes a
connection only from the link's producer process (`SO_PEERCRED`: this user, and the pid the
producer's `run_info` gave; any pid of this user where the link accepts any producer, as a
bench's does); a refused one is counted as foreign. What arrives still passes the input's
screen (type, sequence), as a Zenoh sample does.

Flow: frames are `[length u32][flags u32][payload]`. At most `queue` messages are in flight,
on the socket or drained into the input's queue and not yet taken by the node's thread: the
consumer answers each message that left the input (taken by the node, refused or held by the
screen, an end of stream) with the count that left (`consumed`; every message: at a saturated
link the queue then stays full, as status shows it), and a producer at the bound waits in the
socket for an answer (no polling), then takes the others there. A message the screen holds
(it came ahead of a missing number) has left the socket and is credited, so the socket and the
queue hold `queue`, the screen up to `queue` more and the node's thread one: at most
`2 * queue + 1` of the link's messages in the consumer at once. A closed or dead peer ends the
doorbell on both sides: the producer stops ringing it, the node's thread wakes once and then
waits for pokes only (`poke`, `close`; the executor ends the input of a vanished producer).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import re
import select
import shutil
import socket
import struct
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from rvdslam.runtime.shm import alive

log = logging.getLogger("rvdslam")

_FRAME = struct.Struct("<II")  # payload length, flags
_CREDIT = struct.Struct("<Q")  # messages the consumer has taken
DATA, HELLO = 0, 1  # flags: a message of the link; the producer's first frame
_DIR = re.compile(r"^rvdslam-bell-(\d+)-")
HELLO_WAIT_S = 1.0  # the producer sends its hello right after connecting
CONNECT_WAIT_S = 1.0  # a connect (and its hello) to a consumer's doorbell, then Zenoh only
_made: set[Path] = set()
_swept = False


def _private_dir() -> Path:
    """A fresh 0700 directory for one doorbell (named by our pid, so that one left by a killed
    process can be removed by the next)."""
    global _swept
    if not _swept:
        _swept = True
        _sweep_stale()
    path = Path(tempfile.mkdtemp(prefix=f"rvdslam-bell-{os.getpid()}-"))  # mode 0700
    _made.add(path)
    return path


def _sweep_stale() -> None:
    with contextlib.suppress(OSError):
        for entry in os.scandir(tempfile.gettempdir()):
            m = _DIR.match(entry.name)
            if m and entry.is_dir(follow_symlinks=False) and not alive(int(m.group(1))):
                shutil.rmtree(entry.path, ignore_errors=True)


@atexit.register
def _remove_all() -> None:
    for path in list(_made):
        shutil.rmtree(path, ignore_errors=True)
    _made.clear()


def _read_exact(sock: socket.socket, n: int) -> bytes | None:
    """`n` bytes from a blocking socket, None if the peer closed it first."""
    data = sock.recv(n, socket.MSG_WAITALL) if n else b""
    while len(data) < n:  # MSG_WAITALL returns early only on a signal or the end
        more = sock.recv(n - len(data), socket.MSG_WAITALL)
        if not more:
            return None
        data += more
    return data


def _read_frame(sock: socket.socket) -> tuple[int, bytes] | None:
    """(flags, payload) of the next frame, None if the peer closed the socket."""
    head = _read_exact(sock, _FRAME.size)
    if head is None:
        return None
    n, flags = _FRAME.unpack(head)
    payload = _read_exact(sock, n)
    return None if payload is None else (flags, payload)


def _send_frame(sock: socket.socket, flags: int, payload: bytes) -> None:
    """One frame, without joining the payload to its header (a 1 MB inline message)."""
    parts = [memoryview(_FRAME.pack(len(payload), flags)), memoryview(payload)]
    while parts:
        n = sock.sendmsg(parts)
        while parts and n >= len(parts[0]):
            n -= len(parts[0])
            parts.pop(0)
        if parts:
            parts[0] = parts[0][n:]


class Doorbell:
    """The consumer's side: one per direct inlet, read by the node's thread only (`recv`),
    except `poke` and `close`."""

    def __init__(self, key: str, queue: int) -> None:
        self.key, self.queue = key, max(1, queue)
        self._dir = _private_dir()
        path = self._dir / "bell"
        self._listener: socket.socket | None = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._listener.bind(str(path))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.offer = json.dumps({"path": str(path), "queue": self.queue}).encode()
        self._poke_r, self._poke_w = os.pipe()
        os.set_blocking(self._poke_w, False)
        self._poll = select.poll()  # not `select`: a busy process may have fds past 1024
        self._poll.register(self._poke_r, select.POLLIN)
        self._data = select.poll()  # the socket alone: is a message there now?
        self._conn: socket.socket | None = None
        self.first: int | None = None  # the link sequence number it rings from, once rung
        self.taken = 0  # messages read from the socket
        self.gone = False  # the producer closed it (or died)
        self._closed = False
        self._reading = False
        self._lock = threading.Lock()  # no close under a reading thread

    def answer(self, allowed: Callable[[int], bool]) -> list[int]:
        """Take the producer's connection if it rang (non-blocking), from a process `allowed`
        by pid; returns the pids of the refused ones. Sets `first` once taken."""
        refused: list[int] = []
        while self._listener is not None and self.first is None:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, OSError):
                return refused
            creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
            pid, uid, _ = struct.unpack("3i", creds)
            first = self._hello(conn) if uid == os.getuid() and allowed(pid) else None
            if first is None:
                refused.append(pid)
                conn.close()
                continue
            self._conn, self.first = conn, first
            self._poll.register(conn, select.POLLIN)
            self._data.register(conn, select.POLLIN)
            self._stop_listening()  # one producer a link: nobody else connects from now on
        return refused

    def _hello(self, conn: socket.socket) -> int | None:
        """The first link sequence number the producer's hello names, if it is for this key."""
        conn.setblocking(True)
        conn.settimeout(HELLO_WAIT_S)
        try:
            frame = _read_frame(conn)
            said = json.loads(frame[1]) if frame is not None and frame[0] == HELLO else {}
        except (OSError, ValueError):
            return None
        finally:
            conn.settimeout(None)
        first = said.get("first") if isinstance(said, dict) else None
        ok = isinstance(first, int) and said.get("key") == self.key
        return first if ok else None

    def _stop_listening(self) -> None:
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        shutil.rmtree(self._dir, ignore_errors=True)
        _made.discard(self._dir)

    def recv(self, block: bool = True) -> bytes | None:
        """The next message's payload, waiting for it (`block`) or only if one is there; None
        for a poke, once the producer closed the doorbell (until the next poke) or after
        `close`. What it returns is in flight until `consumed` says it left the input."""
        with self._lock:
            if self._closed or self._conn is None:
                return None
            self._reading = True
        try:
            ready = self._ready(self._conn, block)
            return self._read(self._conn, wake=not block) if ready else None
        finally:
            self._reading = False

    def _ready(self, conn: socket.socket, block: bool) -> bool:
        if not block:
            return not self.gone and bool(self._data.poll(0))
        ready = [fd for fd, _ in self._poll.poll()]
        if self._poke_r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(self._poke_r, 4096)
            return False
        return True

    def _read(self, conn: socket.socket, wake: bool) -> bytes | None:
        """One frame's payload; None at the end (`wake`: the next wait returns once, as a
        blocking read that found the end did)."""
        try:
            frame = _read_frame(conn)
        except OSError:
            frame = None
        if frame is None:  # from now on only pokes wake it
            self.gone = True
            self._poll.unregister(conn)
            self._data.unregister(conn)
            if wake:
                self.poke()
            return None
        self.taken += 1
        return frame[1]

    def consumed(self, count: int) -> None:
        """`count` messages of the doorbell have left the input (taken by the node, refused by
        the screen, an end of stream): answer the producer with that count (its credit)."""
        if self._conn is not None:
            with contextlib.suppress(OSError):  # it left: nothing waits for the answer
                self._conn.sendall(_CREDIT.pack(count))

    def poke(self) -> None:
        """Wake the node's thread waiting in `recv` (or have its next `recv` return at once);
        nothing once closed (the executor pokes every input when a producer goes: the pipe's fd
        number may by then name another file)."""
        with self._lock:
            if self._closed:
                return
            with contextlib.suppress(BlockingIOError, OSError):
                os.write(self._poke_w, b"!")

    def close(self) -> None:
        """Leave: the producer sees the socket close and stops ringing."""
        self.poke()
        with self._lock:
            self._closed = True
        deadline = time.monotonic() + 1.0
        while self._reading and time.monotonic() < deadline:
            time.sleep(0.001)
        self._stop_listening()
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.shutdown(socket.SHUT_RDWR)
            self._conn.close()
        with self._lock:  # no poke writes to a closed fd number
            poke_r, poke_w, self._poke_r, self._poke_w = self._poke_r, self._poke_w, -1, -1
        for fd in (poke_r, poke_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)


class Ringer:
    """The producer's side of one doorbell: called from the producing node's thread only."""

    def __init__(self, offer: dict, key: str, first: int) -> None:
        self.queue = int(offer["queue"])
        self.sent = self.acked = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # a consumer whose listen backlog is full (its node not answering) must not hold
            # the producer: the caller then stays on Zenoh
            self._sock.settimeout(CONNECT_WAIT_S)
            self._sock.connect(str(offer["path"]))
            hello = json.dumps({"key": key, "first": first}).encode()
            _send_frame(self._sock, HELLO, hello)
            self._sock.settimeout(None)
        except OSError:
            self._sock.close()
            raise

    def send(self, payload: bytes) -> None:
        """Ring with one message, first waiting while `queue` are not taken yet; OSError once
        the consumer left."""
        while self.sent - self.acked >= self.queue:
            self._read_credits()
        _send_frame(self._sock, DATA, payload)
        self.sent += 1

    def _read_credits(self) -> None:
        """Wait for the consumer's answer, then take every other one already there. No timeout:
        a consumer that is stopped (SIGSTOP) holds the producer here for as long, which is the
        back-pressure of a lossless link; one that died closes the socket and ends the wait."""
        credit = _read_exact(self._sock, _CREDIT.size)
        while credit is not None:
            self.acked = max(self.acked, _CREDIT.unpack(credit)[0])
            try:
                more = self._sock.recv(_CREDIT.size, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            rest = _read_exact(self._sock, _CREDIT.size - len(more)) if more else None
            credit = None if rest is None else more + rest
        raise ConnectionError("the consumer closed its doorbell")

    def close(self) -> None:
        self._sock.close()


class Ringers:
    """The doorbells one output rings: those its shared-memory readers offer (`offers`: reader
    name -> offer), each connected at the first message after it was offered."""

    def __init__(self, key: str, offers: Callable[[], dict[str, bytes]]) -> None:
        self.key, self._offers = key, offers
        self._rung: dict[str, Ringer] = {}
        self._tried: set[str] = set()  # a doorbell is rung once: after that it is done

    def __bool__(self) -> bool:
        return bool(self._rung)

    def connect(self, lseq: int) -> bool:
        """Connect the doorbells offered since, to be rung from message `lseq` on; whether
        there was one: its reader leaves Zenoh once Zenoh brings it that message, so Zenoh
        must have it first (a message larger than the socket's buffer waits for the reader)."""
        new = False
        for name, raw in self._offers().items():
            if name not in self._tried:
                self._tried.add(name)
                new = self._connect(name, raw, lseq) or new
        return new

    def ring(self, payload: bytes) -> None:
        """Send one message to every doorbell connected."""
        for name, ringer in list(self._rung.items()):
            try:
                ringer.send(payload)
            except OSError:  # the consumer left (its node stopped, its process died)
                ringer.close()
                del self._rung[name]

    def _connect(self, name: str, raw: bytes, first: int) -> bool:
        try:
            self._rung[name] = Ringer(json.loads(raw), self.key, first)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("output %s: the doorbell of reader %s: %s", self.key, name, exc)
            return False
        return True

    def close(self) -> None:
        for ringer in self._rung.values():
            ringer.close()
        self._rung.clear()
