"""The chaser-ground link going down, through Toxiproxy (the proxy disabled: every connection
cut, none accepted, as when the ground station loses the spacecraft). Within `outage_s` the
chaser keeps its sensor rate, the link resumes by itself, every pose reaches the ground,
realtime frames of the outage are dropped and counted, and both sides exit 0. Beyond it both
fail with exit 1, naming the link and the outage, their outputs flushed."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tests import toxiproxy
from tests.test_link_radio import pose_stamps, proxy_server, run_split

__all__ = ["proxy_server"]  # the fixture, shared with the radio tests

RATE = 30.0
OUTAGE_S = 10.0


def graph(count: int, outage_s: float) -> str:
    return f"""\
name: outage
mode: realtime
outage_s: {outage_s}
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser,
           params: {{count: {count}, width: 64, height: 48, rate_hz: {RATE}}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser,
           inputs: {{frames: {{from: cam/frames, mode: lossless}}}}}}
  traj:  {{type: trajectory_writer, machine: ground,
           inputs: {{poses: {{from: relay/poses, mode: lossless}}}}}}
  sink:  {{type: "tests.nodes:SlowSink", machine: ground, params: {{path: ground.json}},
           inputs: {{frames: {{from: relay/frames, mode: realtime, queue: 4}}}}}}
"""


def outage(down_s: float | None, silent: bool = False):
    """Once the ground has written 30 poses, take the link down for `down_s` (None: for good):
    cut (the proxy disabled), or `silent` (Toxiproxy's timeout toxic: connections stay open,
    every byte is dropped, so only Zenoh's lease notices)."""

    def during(tp: toxiproxy.Toxiproxy, proxies: list[str], outs: dict[str, Path]) -> None:
        trajectory = outs["ground"] / "trajectory.txt"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if trajectory.exists() and len(trajectory.read_text().splitlines()) > 30:
                break
            time.sleep(0.1)
        set_link(tp, proxies, up=False, silent=silent)
        if down_s is not None:
            time.sleep(down_s)
            set_link(tp, proxies, up=True, silent=silent)

    return during


def set_link(tp: toxiproxy.Toxiproxy, proxies: list[str], up: bool, silent: bool) -> None:
    for p in proxies:
        if not silent:
            tp.enable(p, up)
            continue
        for stream in ("upstream", "downstream"):
            if up:
                tp.remove_toxic(p, "timeout", stream)
            else:
                tp.toxic(p, "timeout", stream, timeout=0)


def test_an_outage_within_outage_s_loses_no_pose(tmp_path: Path, proxy_server) -> None:
    count = int(20 * RATE)  # 20 s of frames: the 10 s outage falls well inside
    r = run_split(tmp_path, proxy_server, graph(count, 20), "outage", during=outage(OUTAGE_S))
    assert r["codes"] == {"ground": 0, "chaser": 0}, r["stderr"]
    cam = r["chaser"]["nodes"]["cam"]
    assert cam["out"] == count and cam["rate_hz"] > 0.9 * RATE  # tracking went on at its rate
    assert np.allclose(pose_stamps(r["outs"]["ground"]), np.arange(count) / RATE, atol=1e-6)
    poses = r["ground"]["nodes"]["traj"]["links"]["poses"]
    assert poses["received"] == count and poses["dropped"] == 0 and not poses.get("rejected")
    backlog = r["chaser"]["nodes"]["relay"]["backlog"]["poses"]
    assert backlog["outages"] == 1 and backlog["held"] >= 0.8 * OUTAGE_S * RATE
    assert backlog["undelivered"] == 0
    frames = r["ground"]["nodes"]["sink"]["links"]["frames"]
    assert frames["emitted"] == count
    assert frames["dropped"] >= 0.8 * OUTAGE_S * RATE  # the outage's frames, counted
    assert frames["received"] + frames["dropped"] == count


def test_an_outage_beyond_outage_s_fails_naming_the_link(tmp_path: Path, proxy_server) -> None:
    count = int(20 * RATE)
    r = run_split(tmp_path, proxy_server, graph(count, 3), "cut", during=outage(None))
    assert r["codes"] == {"ground": 1, "chaser": 1}, r["stderr"]
    for machine, other in (("ground", "chaser"), ("chaser", "ground")):
        (failure,) = r[machine]["failures"]  # once per machine, naming the link that gave up
        assert failure["message"].startswith("link ") and "->" in failure["message"]
        assert f"machine {other!r} out of reach" in failure["message"]
        assert "longer than its outage_s of 3 s" in failure["message"]
        assert r[machine]["status"] == "failed"
    ground = pose_stamps(r["outs"]["ground"])  # what arrived before the cut, kept
    assert len(ground) >= 25 and np.allclose(ground, np.arange(len(ground)) / RATE, atol=1e-6)
    assert r["chaser"]["nodes"]["relay"]["backlog"]["poses"]["undelivered"] > 0
