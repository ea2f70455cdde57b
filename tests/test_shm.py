"""Shared memory between processes of one host (`runtime.shm`), with real Zenoh sessions and
real segments in /dev/shm: slots are never reused under a reader, hostile descriptors are
refused, and no segment outlives its process (normal end, a failed node, SIGTERM)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime import keys, shm
from rvdslam.runtime.bus import LOCAL, Inlet, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.codec import frame_header, layout
from rvdslam.runtime.screen import ANY
from tests.conftest import REPO, read_summary, rvdslam, spawn, wait_until, write_graph

pytestmark = pytest.mark.skipif(not shm.available(), reason="no /dev/shm on this host")
H, W = 424, 512  # a 1 MB RGB-D frame: well above shm.MIN_BYTES


def _frame(i: int) -> RGBDFrame:
    return RGBDFrame(
        seq=i, depth=np.full((H, W), i, np.uint16), color=np.full((H, W, 3), i % 251, np.uint8)
    )


class _Link:
    """A producer session and a consumer session in this process, linked over Zenoh only."""

    def __init__(self, queue: int = 4, mode: str = "lossless") -> None:
        ep = free_tcp_endpoint()
        self.consumer, self.producer = open_session([ep], []), open_session([], [ep])
        self.key = keys.data("shm-unit", "cam", "frames")
        self.wake = threading.Condition()
        self.inlet = Inlet(self.consumer, self.key, mode, queue, self.wake)
        LOCAL.remove(self.inlet)  # stands for another process: Zenoh delivers, not the router
        self.inlet.screen.expect(ANY)
        self.out = Outlet(self.producer, self.key)
        wait_until(lambda: self.out.matched() and self.out.slots and self.out.slots._readers)

    def send_in_background(self, n: int) -> threading.Thread:
        """A started thread sending frames 0..n-1, then the end of stream."""

        def send() -> None:
            for i in range(n):
                self.out.send(_frame(i), time.time())
            self.out.send_eos()

        sender = threading.Thread(target=send)
        sender.start()
        return sender

    def take(self) -> RGBDFrame | None:
        """The next message (None at the end of stream)."""
        with self.wake:
            while True:
                item = self.inlet.pop()
                if item is not None:
                    return item.msg
                if self.inlet.eos:
                    return None
                self.wake.wait(0.5)

    def close(self) -> None:
        self.inlet.close()
        self.out.close()
        self.consumer.close()
        self.producer.close()


def test_a_reader_that_keeps_every_frame_never_sees_one_overwritten() -> None:
    link = _Link()
    n = 3 * shm.MIN_SLOTS * 2  # several times round the ring
    try:
        sender = link.send_in_background(n)
        kept = []
        while (msg := link.take()) is not None:
            assert not msg.depth.flags.writeable  # read-only, as everything from the bus
            kept.append(msg)  # a node holding frames: their slots must not be reused
        sender.join()
        assert [m.seq for m in kept] == list(range(n))
        assert all((m.depth == m.seq).all() and (m.color == m.seq % 251).all() for m in kept)
        reader = link.inlet.reader
        assert reader is not None and reader.in_place >= 1
        assert reader.copied >= n - reader.in_place  # past half the ring it takes copies
        assert link.out.slots.stats["in_slots"] == n
    finally:
        link.close()


def test_a_slow_lossless_reader_holds_the_producer_back() -> None:
    link = _Link(queue=2)
    n = 4 * shm.MIN_SLOTS
    try:
        sender = link.send_in_background(n)
        seen = []
        while (msg := link.take()) is not None:
            assert (msg.depth == msg.seq).all()  # still what was written: not reused under us
            seen.append(msg.seq)
            del msg
            time.sleep(0.01)
        sender.join()
        assert seen == list(range(n))
        stats = link.out.slots.stats
        assert stats["waited_s"] > 0 and stats["in_slots"] == n and stats["no_slot"] == 0
    finally:
        link.close()


def _loaned(link: _Link, i: int) -> RGBDFrame:
    """Frame `i` written by its producer straight into a loaned slot."""
    a = link.out.loan(depth=((H, W), np.uint16), color=((H, W, 3), np.uint8))
    a["depth"][:], a["color"][:] = i, i % 251
    return RGBDFrame(seq=i, depth=a["depth"], color=a["color"], gt_pose=np.eye(4) * i)


def test_a_loaned_frame_travels_without_a_copy_and_arrives_whole() -> None:
    link = _Link()
    n = 3 * shm.MIN_SLOTS  # round the ring
    try:
        for i in range(n):
            link.out.send(_loaned(link, i), time.time())
            msg = link.take()
            assert msg.seq == i and (msg.depth == i).all() and (msg.color == i % 251).all()
            assert (msg.gt_pose == np.eye(4) * i).all()  # not loaned: copied after the loan
            del msg
        stats = link.out.slots.stats
        assert stats["loaned"] == n and stats["in_slots"] == n and stats["no_slot"] == 0
        assert link.inlet.reader.in_place == n
    finally:
        link.close()


def test_a_loaned_slot_is_not_reused_while_its_arrays_or_views_live() -> None:
    link = _Link()
    try:
        kept = _loaned(link, 7)
        view = kept.depth[100:]  # numpy's views point at the loan, not at the ring
        link.out.send(kept, time.time())
        del kept
        assert link.take().seq == 7
        for i in range(8, 8 + 3 * shm.MIN_SLOTS):  # the consumer released slot 7 long ago
            link.out.send(_loaned(link, i), time.time())
            assert link.take().seq == i
        assert (view == 7).all()  # never written under the producer's view
    finally:
        link.close()


def test_a_loan_without_a_shared_memory_reader_is_plain_memory() -> None:
    ep = free_tcp_endpoint()
    consumer, producer = open_session([ep], [], slots=False), open_session([], [ep], slots=False)
    out = Outlet(producer, keys.data("shm-unit", "cam", "bytes"))
    try:
        a = out.loan(depth=((H, W), np.uint16))
        assert out.slots is None and a["depth"].flags.owndata  # np.empty: nothing lent
    finally:
        out.close()
        consumer.close()
        producer.close()


def _forged(link: _Link, desc: list, lseq: int) -> bytes:
    lay = layout(_frame(0), {"lseq": lseq})
    return frame_header({**lay.header, "shm": desc})


def test_hostile_descriptors_are_refused_and_the_link_goes_on() -> None:
    link = _Link()
    try:
        link.out.send(_frame(0), time.time())
        assert link.take().seq == 0
        ring = link.out.slots._ring
        assert ring is not None
        forgeries = [
            [shm.HOST, ring.name, ring.slots, 1, []],  # a slot past the segment's end
            [shm.HOST, ring.name, -1, 1, []],
            [shm.HOST, "../../etc/passwd", 0, 1, []],  # not a segment of ours
            [shm.HOST, "rvdslam-1-999999", 0, 1, []],  # ours by name, but no such segment
            ["elsewhere", ring.name, 0, 1, []],  # another host's
            [shm.HOST, ring.name, 0, 10**9, []],  # a stamp the slot does not hold
            "not a descriptor",
        ]
        # numbered next in line: a lossless input holds numbers past the next one (runtime.screen)
        for i, desc in enumerate(forgeries):
            link.out._put(_forged(link, desc, lseq=1 + i))
        # arrays that would reach past the slot: the stamp is right, the offsets are not
        lay = layout(_frame(0), {"lseq": len(forgeries) + 1})
        lay.header["arrays"]["depth"][2] = ring.slot_size - 8
        link.out._put(frame_header({**lay.header, "shm": [shm.HOST, ring.name, 0, 1, []]}))
        wait_until(lambda: link.inlet.screen.total == len(forgeries) + 1)
        assert link.inlet.screen.rejected == {"undecodable": len(forgeries) + 1}
        link.out.sent = len(forgeries) + 2
        link.out.send(_frame(7), time.time())
        link.out.send_eos()
        assert link.take().seq == 7 and link.take() is None
    finally:
        link.close()


# --- no segment outlives its process ----------------------------------------------------
def _graph(count: int, rate_hz: float, fail_at: int = -1) -> str:
    return f"""\
name: shm-ends
nodes:
  cam: {{type: "tests.nodes:FrameSource", params: {{count: {count}, rate_hz: {rate_hz}}}}}
  sink: {{type: "tests.nodes:SlowSink", inputs: {{frames: cam/frames}},
          params: {{fail_at: {fail_at}}}, process: consumer}}
"""


def _leaked(since: float) -> list[str]:
    """Segments made since `since` whose process is gone."""
    out = []
    for entry in os.scandir(shm.SHM_DIR):
        m = shm._NAME.match(entry.name)
        if m and entry.stat().st_ctime >= since and not shm._alive(int(m.group(1))):
            out.append(entry.name)
    return out


@pytest.mark.parametrize("end", ["normal", "failed node", "sigterm"])
def test_no_segment_outlives_a_run(tmp_path: Path, end: str) -> None:
    t0 = time.time() - 1
    out = tmp_path / "run"
    if end == "sigterm":
        g = write_graph(tmp_path, _graph(100000, 30.0))
        proc = spawn("run", str(g), "--out", str(out), "--quiet")
        partial = out / "seen.json.partial"
        wait_until(lambda: partial.exists() and partial.stat().st_size > 0, timeout=120)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
    else:
        g = write_graph(tmp_path, _graph(60, 30.0, fail_at=30 if end == "failed node" else -1))
        res = rvdslam("run", str(g), "--out", str(out), "--quiet")
        assert res.returncode == (1 if end == "failed node" else 0), res.stderr
    link = read_summary(out)["nodes"]["sink"]["links"]["frames"]
    assert link["shm_in_place"] > 0  # the frames did travel in shared memory
    assert _leaked(t0) == []


def test_real_frames_read_into_loans_arrive_unchanged(tmp_path: Path, redkitchen: Path) -> None:
    out = tmp_path / "run"
    g = write_graph(
        tmp_path,
        f"""\
name: shm-loan
nodes:
  cam: {{type: tum_reader, process: reader, params: {{path: '{redkitchen}', stop: 8}}}}
  rec: {{type: recorder, inputs: {{frames: cam/frames}}}}
""",
    )
    res = rvdslam("run", str(g), "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    nodes = read_summary(out)["nodes"]
    sent = nodes["cam"]["shm_out"]["frames"]
    assert sent["loaned"] == sent["in_slots"] == 8  # the reader decoded into lent slots
    link = nodes["rec"]["links"]["frames"]
    assert link["shm_in_place"] >= 1 and link["shm_in_place"] + link["shm_copied"] == 8
    for kind in ("depth", "rgb"):
        names = [
            ln.split()[1]
            for ln in (out / "recording" / f"{kind}.txt").read_text().splitlines()[-8:]
        ]
        for name in names:
            a = cv2.imread(str(out / "recording" / name), cv2.IMREAD_UNCHANGED)
            b = cv2.imread(str(redkitchen / name), cv2.IMREAD_UNCHANGED)
            assert a is not None and np.array_equal(a, b), name


def test_shared_memory_false_sends_bytes_between_processes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    g = write_graph(tmp_path, "shared_memory: false\n" + _graph(60, 30.0))
    res = rvdslam("run", str(g), "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    link = read_summary(out)["nodes"]["sink"]["links"]["frames"]
    assert link["received"] == 60 and "shm_in_place" not in link and "doorbell" not in link
    bad = write_graph(tmp_path, "shared_memory: maybe\n" + _graph(60, 30.0), "bad.yaml")
    res = rvdslam("check", str(bad))
    assert res.returncode == 2 and "shared_memory" in res.stderr + res.stdout


def test_a_process_that_never_closes_its_session_still_exits() -> None:
    # a matching listener with a Python thread of its own kept such a process alive forever
    code = (
        "from rvdslam.runtime.bus import Inlet, Outlet, open_session\n"
        "import threading\n"
        "s = open_session([], [])\n"
        "Outlet(s, 'rvdslam/exit-unit/cam/frames')\n"
        "Inlet(s, 'rvdslam/exit-unit/cam/frames', 'lossless', 4, threading.Condition())\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, timeout=60, capture_output=True)
    assert res.returncode == 0, res.stderr
