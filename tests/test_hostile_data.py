"""Hostile data does not kill nodes: undecodable, wrongly typed, foreign, replayed and
out-of-order samples and forged ends of stream are counted per link and dropped; a lossless
link still takes every genuine message in order when a copy overtakes it."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime import keys
from rvdslam.runtime.bus import LOCAL, Inlet, InletGroup, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.codec import encode, encode_control
from rvdslam.runtime.screen import EOS
from tests.conftest import read_summary, spawn, write_graph

MALFORMED = b"RVDM\x01\x00\xff\xff\xff\x7fgarbage"  # 17 bytes: a header length past the end


def _wait(predicate, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _forge_all(session: zenoh.Session, key: str, genuine: zenoh.Sample) -> None:
    """Each forgery once: malformed, wrong type, foreign pose, foreign end, replay."""
    pub = session.declare_publisher(key)
    _wait(lambda: pub.matching_status.matching, "the forger to reach the consumer")
    assert len(MALFORMED) == 17
    pub.put(MALFORMED)
    pub.put(encode(RGBDFrame(seq=0, stamp=0.0, depth=np.zeros((2, 2), np.uint16)), {"lseq": 10**6}))
    pub.put(encode(Pose(seq=99, stamp=99.0, T=np.eye(4) * 7), {"lseq": 10**6}))
    pub.put(encode_control(EOS, {"count": 1}))
    # a replay carries the producer's own source id: only its sequence number gives it away
    pub.put(genuine.payload.to_bytes(), source_info=genuine.source_info)


def test_each_forgery_is_counted_and_the_link_goes_on() -> None:
    ep, ep2 = free_tcp_endpoint(), free_tcp_endpoint()
    consumer, producer = open_session([ep], []), open_session([ep2], [ep])
    forger = open_session([], [ep, ep2])  # an outsider who reaches both
    key = keys.data("hostile-unit", "tracker", "poses")
    try:
        group = InletGroup(wake=threading.Condition())
        inlet = Inlet(consumer, key, "lossless", 64, group.wake, accepts=Pose)
        group.inlets["poses"] = inlet
        LOCAL.remove(inlet)  # the consumer stands for another process: Zenoh delivers only
        out = Outlet(producer, key)
        inlet.screen.expect(str(producer.zid()))
        sniffed: list[zenoh.Sample] = []
        _wait(out.matched, "the producer to see its consumer")
        tap = forger.declare_subscriber(key, sniffed.append)
        time.sleep(0.5)  # the tap's declaration reaches the producer
        for i in range(3):
            out.send(Pose(seq=i, stamp=float(i)), None)
        _wait(lambda: len(sniffed) == 3 and inlet.depth == 3, "three genuine poses")
        tap.undeclare()
        _forge_all(forger, key, sniffed[1])
        _wait(lambda: inlet.screen.total == 5, "five rejections")
        assert inlet.screen.rejected == {"undecodable": 1, "type": 1, "foreign": 2, "sequence": 1}
        assert not inlet.eos  # the forged end of stream was not taken
        out.send(Pose(seq=3, stamp=3.0), None)
        out.send_eos()
        _wait(lambda: inlet.eos, "the producer's end of stream")
        taken = [group.next(timeout=1.0) for _ in range(4)]
        assert [d.msg.seq for _, d in taken] == [0, 1, 2, 3]
        assert group.next(timeout=0.2) is None and group.all_drained
    finally:
        for s in (consumer, producer, forger):
            s.close()


def test_forgeries_against_a_split_run_leave_its_outputs_unchanged(tmp_path: Path) -> None:
    eps = [free_tcp_endpoint() for _ in range(4)]
    g = write_graph(
        tmp_path,
        f"""\
name: hostile
machines:
  chaser: {{listen: "{eps[0]}", control: "{eps[1]}"}}
  ground: {{listen: "{eps[2]}", control: "{eps[3]}"}}
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser,
           params: {{count: 600, width: 32, height: 24, rate_hz: 60}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser,
           inputs: {{frames: {{from: cam/frames, mode: lossless}}}}}}
  traj:  {{type: trajectory_writer, machine: ground,
           inputs: {{poses: {{from: relay/poses, mode: lossless, queue: 64}}}}}}
# realtime: the camera is paced at its rate, so the forger has time; every link is lossless
""",
    )
    outs = {m: tmp_path / m for m in ("chaser", "ground")}
    procs = {
        m: spawn("run", str(g), "--machine", m, "--out", str(outs[m]), "--mode", "realtime")
        for m in ("ground", "chaser")
    }
    forger = open_session([], eps)  # an outsider who reaches every endpoint of both machines
    try:
        sniffed: list[zenoh.Sample] = []
        run = _run_id(forger)
        key = keys.data(run, "relay", "poses")
        tap = forger.declare_subscriber(key, sniffed.append)
        _wait(lambda: len(sniffed) >= 5, "genuine poses on the link")
        tap.undeclare()
        _forge_all(forger, key, sniffed[2])
        codes = {m: p.wait(timeout=120) for m, p in procs.items()}
    finally:
        forger.close()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert codes == {"ground": 0, "chaser": 0}, {m: p.stderr.read() for m, p in procs.items()}
    lines = [
        ln for ln in (outs["ground"] / "trajectory.txt").read_text().splitlines() if ln[:1] != "#"
    ]
    stamps = np.array([float(ln.split()[0]) for ln in lines])
    assert stamps.shape == (600,) and np.allclose(stamps, np.arange(600) / 60, atol=1e-6)
    link = read_summary(outs["ground"])["nodes"]["traj"]["links"]["poses"]
    assert link["rejected"] == {"undecodable": 1, "type": 1, "foreign": 2, "sequence": 1}
    assert link["received"] == 600
    log = (outs["ground"] / "run.log").read_text()
    assert log.count("rejected a message (foreign") == 1  # logged once per kind


def _run_id(session: zenoh.Session) -> str:
    """What an outsider learns by asking: the run's id."""
    found: list[str] = []

    def ask() -> bool:
        for r in session.get(keys.run_info("*"), timeout=2):
            if r.ok is not None:
                found.append(json.loads(r.ok.payload.to_string())["run"])
        return bool(found)

    _wait(ask, "the ground's run to answer")
    return found[0]


def _parked_link(mode: str, queue: int) -> tuple[list[zenoh.Session], Inlet, InletGroup, Outlet]:
    """A consumer whose producer is not named yet, and that producer, over a real link."""
    ep, ep2 = free_tcp_endpoint(), free_tcp_endpoint()
    consumer, producer = open_session([ep], []), open_session([ep2], [ep])
    forger = open_session([], [ep, ep2])
    key = keys.data(f"parked-{mode}", "tracker", "poses")
    group = InletGroup(wake=threading.Condition())
    inlet = group.inlets["poses"] = Inlet(consumer, key, mode, queue, group.wake, accepts=Pose)
    LOCAL.remove(inlet)  # the consumer stands for another process: Zenoh delivers only
    out = Outlet(producer, key)
    _wait(out.matched, "the producer to see its consumer")
    return [consumer, producer, forger], inlet, group, out


@pytest.mark.parametrize("mode", ["lossless", "realtime"])
def test_samples_before_the_producer_is_named_are_parked_not_refused(mode: str) -> None:
    """Zenoh's thread never waits for the executor to name a producer (it reads the rest of the
    link): what comes earlier waits in order and is screened once the
    producer is named; a realtime input keeps the newest and counts the others as dropped, a
    forger's are counted as foreign."""
    sessions, inlet, group, out = _parked_link(mode, queue=2)
    try:
        forged = sessions[2].declare_publisher(inlet.key)
        _wait(lambda: forged.matching_status.matching, "the forger to reach the consumer")
        forged.put(encode(Pose(seq=50, stamp=50.0), {"lseq": 0}))
        _wait(lambda: len(inlet._parked) == 1, "the forgery parked, the oldest")
        # a realtime link's end of stream goes at a higher priority than its messages: it may
        # overtake the last ones, and must not be pushed out of the park by them
        overtaken = 2 if mode == "realtime" else 0
        for i in range(6 - overtaken):
            out.send(Pose(seq=i, stamp=float(i)), None)
        out.sent += overtaken
        out.send_eos()
        out.sent -= overtaken
        for i in range(6 - overtaken, 6):
            out.send(Pose(seq=i, stamp=float(i)), None)
        # realtime: the newest two parked, the six before them pushed out
        parked = (2, 6) if mode == "realtime" else (8, 0)
        _wait(lambda: (len(inlet._parked), sum(inlet._pushed_out.values())) == parked, "parking")
        assert inlet.stats.received == 0 and inlet.screen.total == 0 and not inlet.eos
        inlet.screen.expect(str(sessions[1].zid()))
        seqs = []
        for _ in range(30):  # ends with the end of stream, well before the 30th
            taken = group.next(timeout=1.0)
            if taken is not None:
                seqs.append(taken[1].msg.seq)
            if group.all_drained:
                break
        assert group.all_drained, f"no end of stream after {seqs}"
        assert inlet.screen.rejected == {"foreign": 1}
        if mode == "lossless":
            assert seqs == [0, 1, 2, 3, 4, 5] and inlet.stats.dropped == 0
        else:  # parked: the end of stream and the newest pose
            assert seqs == [5] and inlet.stats.dropped == 5
        s = inlet.stats
        assert s.received + s.dropped == s.emitted == 6
        out.send(Pose(seq=6, stamp=6.0), None)  # named: no longer parked (its sequence is new)
        _wait(lambda: inlet.depth == 1 or inlet.stats.dropped == 6, "a sample after naming")
        assert not inlet._parked
    finally:
        inlet.close()
        for s in sessions:
            s.close()


def test_a_lossless_input_parks_no_more_once_its_producer_is_named() -> None:
    """Once its producer is named, a lossless input's later samples wait in Zenoh's thread
    behind the parked ones, as for room in a full queue, instead of joining the park: a slow
    consumer then holds `queue` messages, not up to PARK_LIMIT more, and all arrive in order."""
    sessions, inlet, group, out = _parked_link("lossless", queue=2)
    try:
        for i in range(5):
            out.send(Pose(seq=i, stamp=float(i)), None)
        _wait(lambda: len(inlet._parked) == 5, "parking")
        inlet.screen.expect(str(sessions[1].zid()))
        _wait(lambda: inlet.depth == 2 and len(inlet._parked) == 2, "the queue full, 2 parked")
        for i in range(5, 15):  # the consumer takes nothing: these must not park
            out.send(Pose(seq=i, stamp=float(i)), None)
        with pytest.raises(AssertionError, match="timed out"):
            _wait(lambda: len(inlet._parked) > 2, "a sample parked after naming", timeout=2.0)
        seqs = []
        while len(seqs) < 15:
            taken = group.next(timeout=5.0)
            assert taken is not None, f"stalled after {seqs}"
            seqs.append(taken[1].msg.seq)
        assert seqs == list(range(15)) and inlet.stats.dropped == 0 and not inlet._parked
    finally:
        inlet.close()
        for s in sessions:
            s.close()


def test_repeated_ends_of_stream_do_not_fill_a_realtime_park() -> None:
    """Ends of stream are never pushed out of a realtime input's park; a forger repeating
    them before the producer is named gets one parked, not PARK_LIMIT (which would then hold
    Zenoh's thread), and the genuine frames behind it still park and arrive."""
    sessions, inlet, group, out = _parked_link("realtime", queue=2)
    try:
        forged = sessions[2].declare_publisher(inlet.key)
        _wait(lambda: forged.matching_status.matching, "the forger to reach the consumer")
        for _ in range(300):
            forged.put(encode_control(EOS, {"count": 1}))
        _wait(lambda: sum(inlet._pushed_out.values()) == 299, "the repeats refused")
        assert len(inlet._parked) == 1
        for i in range(3):
            out.send(Pose(seq=i, stamp=float(i)), None)
        # the park holds `queue` 2: the forged end and the newest genuine frame
        _wait(lambda: sum(inlet._pushed_out.values()) == 301, "the older frames pushed out")
        assert len(inlet._parked) == 2
        inlet.screen.expect(str(sessions[1].zid()))
        _wait(lambda: inlet.depth == 1, "the newest genuine frame queued")
        assert group.next(timeout=1.0)[1].msg.seq == 2
        assert inlet.screen.rejected.get("foreign", 0) == 300 and not inlet.eos
        assert inlet.stats.dropped == 2
    finally:
        inlet.close()
        for s in sessions:
            s.close()


class _OrderedLink:
    """A named producer and a forger who claims to be it, both reaching one lossless consumer,
    whose thread takes every message until the end of stream (`taken`, sequence numbers)."""

    def __init__(self, direct: bool, queue: int) -> None:
        ep, ep2 = free_tcp_endpoint(), free_tcp_endpoint()
        self.sessions = [open_session([ep], []), open_session([ep2], [ep]), open_session([], [ep])]
        consumer, producer, forger = self.sessions
        key = keys.data(f"ordered-{direct}", "tracker", "poses")
        self.group = InletGroup(wake=threading.Condition())
        self.inlet = Inlet(consumer, key, "lossless", queue, self.group.wake, direct=direct)
        self.group.inlets["poses"] = self.inlet
        LOCAL.remove(self.inlet)  # the consumer stands for another process: Zenoh delivers only
        self.inlet.screen.expect(str(producer.zid()))
        self.out = Outlet(producer, key)
        self.forged = forger.declare_publisher(key)
        _wait(lambda: self.out.matched() and self.forged.matching_status.matching, "the link")
        self.taken: list[int] = []
        self._consumer = threading.Thread(target=self._take_all)
        self._consumer.start()

    def _take_all(self) -> None:
        while not self.group.all_drained:
            got = self.group.next(timeout=0.1)
            if got is not None:
                self.taken.append(got[1].msg.seq)

    def copy(self, seq: int) -> None:
        """The forger puts a copy of the producer's message `seq`, naming the producer."""
        meta = {"lseq": seq, "cap": None, "sent": time.time()}
        self.forged.put(
            encode(Pose(seq=seq, stamp=float(seq)), meta),
            source_info=zenoh.SourceInfo(self.out._pub.id, seq),
        )

    def send(self, *seqs: int) -> None:
        """The producer sends these messages; the numbers it skips die on the way."""
        for seq in seqs:
            self.out.sent = seq
            self.out.send(Pose(seq=seq, stamp=float(seq)), None)

    def held(self) -> list[int]:
        return sorted(self.inlet.screen._held)

    def end(self, count: int) -> None:
        """The producer's end of stream after `count` messages; the consumer's thread ends."""
        self.out.sent = count
        self.out.send_eos()
        self._consumer.join(timeout=30.0)
        assert not self._consumer.is_alive(), f"no end of stream after {self.taken}"

    def close(self) -> None:
        self.inlet.close()
        self._consumer.join(timeout=5.0)
        for s in self.sessions:
            s.close()


@pytest.mark.parametrize("direct", [False, True], ids=["callback", "direct"])
def test_a_copy_that_overtakes_its_genuine_message_waits_for_those_before_it(direct: bool) -> None:
    """CI failed on a split run because a replay of a genuine pose reached the ground before
    the genuine one still in flight: the numbers in between were then refused and lost. On a
    lossless link the copy waits; the genuine one, arriving second, is the repeat refused."""
    link = _OrderedLink(direct, queue=4)
    try:
        link.send(0, 1)
        _wait(lambda: link.taken == [0, 1], "the first two")
        link.copy(3)
        _wait(lambda: link.held() == [3], "the copy held")
        assert link.inlet.screen.total == 0
        link.send(2, 3)
        link.end(4)
        assert link.taken == [0, 1, 2, 3] and link.inlet.screen.rejected == {"sequence": 1}
        s = link.inlet.stats
        assert (s.received, s.emitted, link.inlet.lost) == (4, 4, 0) and not link.held()
    finally:
        link.close()


@pytest.mark.parametrize("direct", [False, True], ids=["callback", "direct"])
def test_a_number_that_never_comes_is_given_up_past_the_queue_and_counted_lost(
    direct: bool,
) -> None:
    """A message that died on the way holds the ones after it back only while they fit the
    input's queue (2): the next one gives it up, it is counted lost, and the stream goes on."""
    link = _OrderedLink(direct, queue=2)
    try:
        link.send(0)
        _wait(lambda: link.taken == [0], "the first")
        link.send(2, 3)  # 1 died
        _wait(lambda: link.held() == [2, 3], "two held")
        assert link.taken == [0] and link.inlet.depth == 0
        link.send(4)
        _wait(lambda: link.taken == [0, 2, 3, 4], "the stream going on without 1")
        link.send(5)
        link.end(6)
        assert link.taken == [0, 2, 3, 4, 5] and link.inlet.screen.total == 0
        s = link.inlet.stats
        assert (s.received, s.emitted, link.inlet.lost) == (5, 6, 1)
    finally:
        link.close()


@pytest.mark.parametrize("direct", [False, True], ids=["callback", "direct"])
def test_the_end_of_stream_takes_what_is_held_and_refuses_numbers_never_sent(
    direct: bool,
) -> None:
    """At the producer's end of stream (it sent `count`), what is held is taken in order, the
    missing numbers before it counted lost; a held number past `count` was never sent."""
    link = _OrderedLink(direct, queue=4)
    try:
        link.send(0, 2)  # 1 died
        link.copy(7)  # a number the producer never sends
        _wait(lambda: link.held() == [2, 7], "two held")
        assert link.taken == [0]
        link.end(3)
        assert link.taken == [0, 2] and link.inlet.screen.rejected == {"sequence": 1}
        s = link.inlet.stats
        assert (s.received, s.emitted, link.inlet.lost) == (2, 3, 1) and not link.held()
    finally:
        link.close()


@pytest.mark.parametrize("direct", [False, True], ids=["callback", "direct"])
def test_a_forced_end_of_stream_takes_what_is_held(direct: bool) -> None:
    """A producer that vanishes (the executor ends its inputs: `Inlet.end_forced`) leaves what
    the screen held behind a missing number: it is taken in order and the gap counted lost,
    as at a real end of stream, not dropped uncounted."""
    link = _OrderedLink(direct, queue=4)
    try:
        link.send(0, 2, 3)  # 1 died, and then the producer
        _wait(lambda: link.held() == [2, 3], "two held")
        assert link.taken == [0]
        link.inlet.end_forced()
        link.group.poke()
        link._consumer.join(timeout=30.0)
        assert not link._consumer.is_alive(), f"no end of stream after {link.taken}"
        assert link.taken == [0, 2, 3] and link.inlet.screen.total == 0 and not link.held()
        s = link.inlet.stats
        assert (s.received, s.emitted, link.inlet.lost) == (3, 4, 1)
    finally:
        link.close()
