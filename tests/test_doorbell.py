"""A direct inlet's doorbell (`runtime.doorbell`) with real Zenoh sessions, real Unix sockets
and real processes: it takes over from Zenoh in order, holds a flooded producer to the input's
queue, wakes for a poke, outlives a killed producer, and lets only the link's producer ring."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import zenoh

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime import keys, shm
from rvdslam.runtime.bus import LOCAL, Inlet, InletGroup, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.codec import encode
from rvdslam.runtime.doorbell import Doorbell, Ringer
from rvdslam.runtime.screen import ANY
from tests.conftest import REPO, read_summary, spawn, wait_until, write_graph

pytestmark = pytest.mark.skipif(not shm.available(), reason="no /dev/shm on this host")


class _Consumer:
    """A node's only, lossless input fed from another session over Zenoh (a direct inlet)."""

    def __init__(self, queue: int = 4, producer: str | None = ANY, pid: int | None = None) -> None:
        self.ep = free_tcp_endpoint()
        self.session = open_session([self.ep], [])
        self.key = keys.data("bell-unit", "cam", "poses")
        self.group = InletGroup()
        self.inlet = Inlet(self.session, self.key, "lossless", queue, self.group.wake, direct=True)
        self.group.inlets["poses"] = self.inlet
        LOCAL.remove(self.inlet)  # stands for another process: Zenoh delivers, not the router
        self.inlet.producer_pid = pid
        if producer is not None:
            self.inlet.screen.expect(producer)
        assert self.inlet.bell is not None

    def take(self, timeout: float = 20.0) -> int | None:
        """The next message's seq, None for a wake-up without one (in a thread: no hang)."""
        got: list = []
        waiter = threading.Thread(target=lambda: got.append(self.group.next(0.1)), daemon=True)
        waiter.start()
        waiter.join(timeout)
        assert got, "the node's thread hung"
        return None if got[0] is None else got[0][1].msg.seq

    def take_all_in_background(self) -> tuple[threading.Thread, list[int]]:
        """A started thread taking every message until the end of stream, and their seqs."""
        seen: list[int] = []

        def take() -> None:
            while (seq := self.take()) is not None:
                seen.append(seq)

        taker = threading.Thread(target=take, daemon=True)
        taker.start()
        return taker, seen

    def close(self) -> None:
        self.inlet.close()
        self.session.close()


def test_a_poke_wakes_it_and_a_flooded_producer_waits_for_its_queue() -> None:
    con = _Consumer(queue=2)
    producer = open_session([], [con.ep])
    out = Outlet(producer, con.key)
    flooded = threading.Event()
    try:
        wait_until(lambda: out.matched() and out.slots and out.slots.offers())
        out.send(Pose(seq=0), time.time())
        assert con.take() == 0
        assert con.inlet._on_bell and con.inlet.bell.taken == 1
        wait_until(lambda: not out._matching)  # it left Zenoh: nothing is put for it any more
        waiter = threading.Thread(target=con.take, daemon=True)
        waiter.start()
        wait_until(lambda: con.inlet.bell._reading)  # the node's thread waits in the doorbell
        con.group.poke()  # a command for the node: it wakes with no message
        waiter.join(10)
        assert not waiter.is_alive() and con.inlet.screen.total == 0

        def flood() -> None:
            for i in range(1, 5000):
                out.send(Pose(seq=i), time.time())
            flooded.set()

        threading.Thread(target=flood, daemon=True).start()
        time.sleep(1.0)
        stalled = out.sent
        time.sleep(0.5)
        assert out.sent == stalled < 5000  # back-pressure: the producer waits for the node
        (ringer,) = out.bells._rung.values()
        assert con.take() == 1
        time.sleep(0.5)
        # in flight - in the socket or drained into the queue, not yet the node's - its queue
        assert ringer.sent - con.inlet.stats.received == 2 and con.inlet.depth >= 1
        assert [con.take() for _ in range(3)] == [2, 3, 4]  # in order
        wait_until(lambda: out.sent > stalled)  # taking some lets it go on
        con.inlet.close()  # the consumer stops: its producer must go on
        assert flooded.wait(20)
    finally:
        con.close()
        out.close()
        producer.close()


def test_a_poke_after_close_writes_into_no_file(tmp_path: Path) -> None:
    """The executor pokes every input when a producer goes, closed ones too: the poke pipe's
    fd numbers, free after `close`, may by then name another file (a summary.json)."""
    bell = Doorbell(keys.data("bell-unit", "cam", "poses"), 4)
    old = bell._poke_w
    bell.close()
    files: list = []
    try:  # the lowest free fd numbers are taken first: the old one among the next few
        while old not in (f.fileno() for f in files) and len(files) < 16:
            files.append(open(tmp_path / f"reused-{len(files)}", "wb"))  # noqa: SIM115
        assert files[-1].fileno() == old
        bell.poke()
    finally:
        for f in files:
            f.close()
    assert all(p.read_bytes() == b"" for p in tmp_path.iterdir())


def test_what_zenoh_brought_before_the_first_ring_arrives_in_order() -> None:
    con = _Consumer(queue=4)
    producer = open_session([], [con.ep])
    out = Outlet(producer, con.key)
    n, early = 40, 5
    try:
        wait_until(lambda: out.matched() and out.slots and out.slots.offers())
        taker, seen = con.take_all_in_background()
        out.bells._tried |= set(out.slots.offers())  # not rung yet: over Zenoh only
        for i in range(early):
            out.send(Pose(seq=i), time.time())
        out.bells._tried.clear()
        for i in range(early, n):
            out.send(Pose(seq=i), time.time())
        out.send_eos()
        taker.join(20)
        assert seen == list(range(n)) and con.inlet.drained
        # rung from the first message after it was offered: those and the end of stream
        assert con.inlet.bell.taken == n - early + 1 and con.inlet.screen.total == 0
        assert con.inlet.stats.received == n and con.inlet.lost == 0
    finally:
        con.close()
        out.close()
        producer.close()


def test_a_forged_sample_does_not_end_the_hand_over_early() -> None:
    """Rung from 6, the input leaves Zenoh at the producer's 5: an undecodable sample that only
    claims the producer's id and Zenoh sequence number 5 must not make it leave before the
    genuine 5 (in flight on Zenoh, it would be lost)."""
    con = _Consumer(queue=4)
    producer, forger = open_session([], [con.ep]), open_session([], [con.ep])
    out = Outlet(producer, con.key)
    forged = forger.declare_publisher(con.key)
    ringer = None
    try:
        wait_until(lambda: out.matched() and out.slots and out.slots.offers())
        wait_until(lambda: forged.matching_status.matching)
        (offer,) = out.slots.offers().values()
        out.bells._tried |= set(out.slots.offers())  # the outlet never rings: the test does
        for i in range(5):
            out.send(Pose(seq=i), time.time())
        assert [con.take() for _ in range(5)] == [0, 1, 2, 3, 4]
        ringer = Ringer(json.loads(offer), con.key, 6)
        forged.put(b"not a message", source_info=zenoh.SourceInfo(out._id, 5))
        assert con.take() is None and con.inlet.screen.rejected == {"undecodable": 1}
        assert not con.inlet._on_bell
        out.send(Pose(seq=5), time.time())  # over Zenoh: the one before the doorbell's first
        assert con.take() == 5 and con.inlet._on_bell
        ringer.send(encode(Pose(seq=6), {"lseq": 6, "cap": None, "sent": time.time()}))
        assert con.take() == 6 and con.inlet.lost == 0
    finally:
        if ringer is not None:
            ringer.close()
        con.close()
        out.close()
        forger.close()
        producer.close()


def test_frames_too_large_for_the_socket_buffer_arrive_whole(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(shm, "MIN_BYTES", 2**30)  # no slot: each 1 MB frame goes inline
    con = _Consumer(queue=2)
    producer = open_session([], [con.ep])
    out = Outlet(producer, con.key)
    n = 20
    try:
        wait_until(lambda: out.matched() and out.slots and out.slots.offers())
        got: list[RGBDFrame] = []

        def take() -> None:
            while (item := con.group.next(0.1)) is not None or not con.inlet.drained:
                if item is not None:
                    got.append(item[1].msg)

        taker = threading.Thread(target=take, daemon=True)
        taker.start()
        for i in range(n):
            depth = np.full((424, 512), i, np.uint16)
            out.send(RGBDFrame(seq=i, depth=depth, color=np.full((424, 512, 3), i, np.uint8)), 0.0)
        out.send_eos()
        taker.join(20)
        assert [f.seq for f in got] == list(range(n))
        assert all((f.depth == f.seq).all() and (f.color == f.seq).all() for f in got)
        assert con.inlet.bell.taken == n + 1 and out.slots.stats["in_slots"] == 0
    finally:
        con.close()
        out.close()
        producer.close()


RINGER = """
import sys, time
from rvdslam.nodes.lib.messages import Pose
from rvdslam.runtime.bus import Outlet, open_session
s = open_session([], [sys.argv[1]])
out = Outlet(s, sys.argv[2])
while not (out.matched() and out.slots.offers()):
    time.sleep(0.01)
for i in range(10**6):
    out.send(Pose(seq=i), time.time())
    time.sleep(0.01)
"""


def test_a_killed_producer_leaves_its_reader_waiting_for_pokes_only() -> None:
    con = _Consumer()
    proc = subprocess.Popen([sys.executable, "-c", RINGER, con.ep, con.key], cwd=REPO)
    try:
        assert [con.take() for _ in range(3)] == [0, 1, 2]
        assert con.inlet._on_bell
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        while (seq := con.take()) is not None:  # what it rang before it died, then a wake-up
            assert seq >= 3
        assert con.inlet.bell.gone
        waiter = threading.Thread(target=con.take, daemon=True)
        waiter.start()
        time.sleep(0.3)
        assert waiter.is_alive()  # no busy loop on the closed socket: it waits for a poke
        with con.group.wake:  # as the executor ends the input of a vanished producer
            con.inlet.eos = True
        con.group.poke()
        waiter.join(10)
        assert not waiter.is_alive() and con.group.all_drained
    finally:
        proc.kill()
        proc.wait()
        con.close()


FOREIGN = """
import json, socket, struct, sys, time
from rvdslam.nodes.lib.messages import Pose
from rvdslam.runtime.codec import encode
path, key = sys.argv[1], sys.argv[2]
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect(path)
for flags, payload in ((2, json.dumps({"key": key, "first": 0}).encode()),
                       (0, encode(Pose(seq=999), {"lseq": 0, "sent": time.time()}))):
    s.sendall(struct.pack("<II", len(payload), flags) + payload)
print("rang", flush=True)
s.settimeout(30)
try:
    print("closed" if s.recv(8) == b"" else "answered", flush=True)
except ConnectionResetError:  # closed with what it sent unread
    print("closed", flush=True)
"""


def test_only_the_links_producer_process_may_ring() -> None:
    con = _Consumer(producer=None, pid=os.getpid())  # its producer is this process
    producer = open_session([], [con.ep])
    con.inlet.screen.expect(str(producer.zid()))
    bell = con.inlet.bell
    path = Path(json.loads(bell.offer)["path"])
    assert path.parent.stat().st_mode & 0o777 == 0o700  # nobody else's processes reach it
    foreign = subprocess.Popen(
        [sys.executable, "-c", FOREIGN, str(path), con.key],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    out = Outlet(producer, con.key)
    try:
        assert foreign.stdout.readline().strip() == "rang"  # first in the queue
        wait_until(lambda: out.matched() and out.slots and out.slots.offers())
        taker, seen = con.take_all_in_background()
        for i in range(10):
            out.send(Pose(seq=i), time.time())
        out.send_eos()
        taker.join(20)
        assert seen == list(range(10))  # the forged message never arrived
        assert foreign.stdout.readline().strip() == "closed"
        assert con.inlet.screen.rejected == {"foreign": 1} and bell.taken == 11
        assert not path.exists()  # rung: nobody else can even connect now
    finally:
        foreign.kill()
        foreign.wait()
        con.close()
        out.close()
        producer.close()


def test_a_split_run_whose_producer_process_is_killed_ends_and_reports_it(tmp_path: Path) -> None:
    g = write_graph(
        tmp_path,
        """\
name: bell-killed
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 100000, rate_hz: 100}, process: camera}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
""",
    )
    out = tmp_path / "run"
    main = spawn("run", str(g), "--out", str(out))
    try:
        deadline = time.monotonic() + 60
        camera = None
        while camera is None:
            assert time.monotonic() < deadline and main.poll() is None, "no camera process"
            kids = psutil.Process(main.pid).children()
            camera = next((k for k in kids if "camera" in " ".join(k.cmdline())), None)
            time.sleep(0.1)
        time.sleep(3.0)  # streaming
        camera.send_signal(signal.SIGKILL)
        code = main.wait(timeout=60)  # no hang: the run ends once the camera is found gone
        err = main.stderr.read()
    finally:
        if main.poll() is None:
            main.kill()
            main.wait()
    assert code == 1, err
    link = read_summary(out)["nodes"]["sink"]["links"]["frames"]
    assert link["doorbell"] > 0 and link["received"] >= link["doorbell"], link
