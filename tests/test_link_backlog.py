"""The backlog of a lossless output whose link goes down: in order, nothing lost, what may
have died in flight sent again (marked), memory bounded, given up cleanly."""

from __future__ import annotations

import threading
import time

import numpy as np

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime.backlog import Backlog, message_bytes


class Link:
    """A link to record what is published, up or down as the test says."""

    def __init__(self) -> None:
        self.up = True
        self.wire: list[tuple[int, bool]] = []  # (lseq, marked replay)

    def publish(self, msg, meta) -> None:
        assert self.up, "published while the link was down"
        self.wire.append((meta["lseq"], bool(meta.get("replay"))))


def send(backlog: Backlog, seqs) -> None:
    for i in seqs:
        backlog.send(Pose(seq=i), {"lseq": i})


def test_an_outage_keeps_order_and_sends_the_last_ones_again() -> None:
    link = Link()
    backlog = Backlog(link.publish, lambda: link.up)
    send(backlog, range(3))
    link.up = False
    send(backlog, range(3, 6))  # kept, not published into nothing
    assert link.wire == [(0, False), (1, False), (2, False)]
    link.up = True
    send(backlog, [6])
    assert link.wire[3:-1] == [(0, True), (1, True), (2, True), (3, False), (4, False), (5, False)]
    assert link.wire[-1] == (6, False)
    assert backlog.stats() == {
        "outages": 1,
        "held": 6,
        "undelivered": 0,
        "peak_kept_bytes": 7 * message_bytes(Pose()),  # all 7 in the replay window
    }


def test_a_full_backlog_holds_the_producer_until_the_link_is_back() -> None:
    link = Link()
    frame = RGBDFrame(depth=np.zeros((100, 100), np.uint16))  # 20 KB of arrays
    budget = 3 * message_bytes(frame)
    backlog = Backlog(link.publish, lambda: link.up, budget=budget)
    link.up = False
    for i in range(3):
        backlog.send(frame, {"lseq": i})
    threading.Timer(0.3, lambda: setattr(link, "up", True)).start()
    t0 = time.monotonic()
    backlog.send(frame, {"lseq": 3})  # no room: waits for the link
    assert time.monotonic() - t0 >= 0.25
    assert [s for s, _ in link.wire] == [0, 1, 2, 3]
    assert backlog.stats()["peak_kept_bytes"] <= budget


def test_a_given_up_link_releases_the_producer_and_counts_what_was_left() -> None:
    link = Link()
    link.up = False
    backlog = Backlog(link.publish, lambda: link.up)
    send(backlog, range(4))
    threading.Timer(0.2, backlog.close).start()
    backlog.drain()  # would wait for the link forever
    assert link.wire == [] and backlog.stats()["undelivered"] == 4
