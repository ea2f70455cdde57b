"""Lossless and realtime flow control with real Zenoh sessions, in one and in two processes
(there the frames travel in shared memory: `runtime.shm`)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from rvdslam.nodes.lib.messages import Pose
from rvdslam.runtime import keys
from rvdslam.runtime.bus import Inlet, InletGroup, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.screen import ANY
from tests.conftest import read_summary, rvdslam, wait_until, write_graph

FRAMES = 2000


def graph(mode: str, split: bool, rate_hz: float = 1000.0, delay_s: float = 0.002) -> str:
    # the source costs nothing; the sink takes `delay_s` per 512x424 RGB-D frame (~1 MB)
    process = ", process: consumer" if split else ""
    return f"""\
name: flow-{mode}
mode: {mode}
nodes:
  cam: {{type: "tests.nodes:FrameSource", params: {{count: {FRAMES}, rate_hz: {rate_hz}}}}}
  sink: {{type: "tests.nodes:SlowSink", inputs: {{frames: cam/frames}},
          params: {{delay_s: {delay_s}}}{process}}}
"""


@pytest.mark.parametrize("split", [False, True], ids=["one-process", "two-processes"])
def test_lossless_delivers_everything_in_order_with_bounded_memory(
    tmp_path: Path, split: bool
) -> None:
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, graph("lossless", split))), "--out", str(out))
    assert res.returncode == 0, res.stderr
    seen = json.loads((out / "seen.json").read_text())
    assert seen == list(range(FRAMES))  # all of them, in order
    s = read_summary(out)
    link = s["nodes"]["sink"]["links"]["frames"]
    assert link["received"] == FRAMES and link["dropped"] == 0 and link["emitted"] == FRAMES
    assert s["nodes"]["cam"]["out"] == FRAMES
    if split:  # the frames travelled in shared memory, most of them read in place
        assert link["shm_in_place"] > FRAMES // 2, link
        # the producer's thread rang the sink's doorbell with all of them and the end of stream
        # (its source starts once it saw the sink's node token, declared after its doorbell's)
        assert link["doorbell"] == FRAMES + 1, link
    # ~2 GB streamed: the producer's memory must not follow (queues are bounded)
    producer = s["processes"]["main"]
    growth = producer["rss_peak_mb"] - producer["rss_start_mb"]
    print(f"producer RSS growth over {FRAMES} frames: {growth:.1f} MB")
    assert growth < 150, producer


@pytest.mark.parametrize("split", [False, True], ids=["one-process", "two-processes"])
def test_realtime_counts_every_drop_and_keeps_newest(tmp_path: Path, split: bool) -> None:
    out = tmp_path / "run"
    # source paced at 400 Hz, consumer at ~40 Hz: ten times slower
    g = graph("realtime", split, rate_hz=400.0, delay_s=0.025)
    res = rvdslam("run", str(write_graph(tmp_path, g)), "--out", str(out))
    assert res.returncode == 0, res.stderr
    seen = json.loads((out / "seen.json").read_text())
    s = read_summary(out)
    link = s["nodes"]["sink"]["links"]["frames"]
    assert link["emitted"] == FRAMES == s["nodes"]["cam"]["out"]
    assert link["received"] == len(seen)
    assert link["received"] + link["dropped"] == link["emitted"]  # exactly: no silent drop
    assert link["dropped"] > FRAMES // 2
    assert all(b > a for a, b in zip(seen, seen[1:], strict=False))  # never an older frame
    assert seen[-1] == FRAMES - 1  # the newest frame at the end is the one worked on
    assert s["nodes"]["sink"]["drops"] == link["dropped"]
    if split:
        assert link["shm_in_place"] + link["shm_copied"] >= link["received"] // 2, link


def test_a_direct_inlet_wakes_for_a_poke_and_never_holds_a_stopped_consumer() -> None:
    # the only input of a node fed from another process: its thread blocks in Zenoh's FIFO
    ep = free_tcp_endpoint()
    consumer, producer = open_session([ep], [], slots=False), open_session([], [ep], slots=False)
    key = keys.data("direct-unit", "cam", "frames")
    group = InletGroup()
    inlet = group.inlets["frames"] = Inlet(consumer, key, "lossless", 2, group.wake, direct=True)
    inlet.screen.expect(ANY)
    out = Outlet(producer, key)
    sent = threading.Event()
    try:
        wait_until(out.matched)
        taken: list = []
        waiter = threading.Thread(target=lambda: taken.append(group.next(0.1)))
        waiter.start()
        wait_until(lambda: inlet._in_recv)
        group.poke()  # a command for the node: it wakes with no message
        waiter.join(10)
        assert not waiter.is_alive() and taken == [None] and inlet.screen.total == 0
        out.send(Pose(seq=0), time.time())
        assert group.next(0.1)[1].msg.seq == 0

        def flood() -> None:  # far more than the FIFO and the socket hold
            for i in range(1, 5000):
                out.send(Pose(seq=i), time.time())
            sent.set()

        threading.Thread(target=flood, daemon=True).start()
        time.sleep(1.0)
        stalled = out.sent
        time.sleep(0.5)
        assert out.sent == stalled < 5000  # back-pressure: the producer waits for us
        inlet.close()  # the consumer stops: its producer must go on
        assert sent.wait(20)
    finally:
        inlet.close()
        out.close()
        consumer.close()
        producer.close()
