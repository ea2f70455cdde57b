"""A graph split over two machines (two processes on loopback): same outputs, failures noticed."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from rvdslam.runtime.bus import free_tcp_endpoint
from tests.conftest import read_summary, rvdslam, spawn, write_graph


def split_graph(count: int, delay_s: float) -> str:
    eps = [free_tcp_endpoint() for _ in range(4)]
    return f"""\
name: split
machines:
  chaser: {{listen: "{eps[0]}", control: "{eps[1]}"}}
  ground: {{listen: "{eps[2]}", control: "{eps[3]}"}}
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser, params: {{count: {count}}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser, inputs: {{frames: cam/frames}}, compress: {{frames: png}}}}
  onboard: {{type: "tests.nodes:SlowSink", machine: chaser, inputs: {{frames: relay/frames}},
             params: {{path: chaser.json}}}}
  sink:  {{type: "tests.nodes:SlowSink", machine: ground, inputs: {{frames: relay/frames}},
          params: {{path: ground.json, delay_s: {delay_s}}}}}
"""


def test_split_gives_the_same_outputs_as_one_process(tmp_path: Path) -> None:
    g = write_graph(tmp_path, split_graph(count=200, delay_s=0.001))
    one = tmp_path / "one"
    res = rvdslam("run", str(g), "--out", str(one))
    assert res.returncode == 0, res.stderr
    chaser_out, ground_out = tmp_path / "chaser", tmp_path / "ground"
    ground = spawn("run", str(g), "--machine", "ground", "--out", str(ground_out))
    chaser = spawn("run", str(g), "--machine", "chaser", "--out", str(chaser_out))
    try:
        assert chaser.wait(timeout=120) == 0, chaser.stderr.read()
        assert ground.wait(timeout=120) == 0, ground.stderr.read()
    finally:
        for p in (chaser, ground):
            if p.poll() is None:
                p.kill()
    assert (chaser_out / "chaser.json").read_text() == (one / "chaser.json").read_text()
    assert (ground_out / "ground.json").read_text() == (one / "ground.json").read_text()
    assert json.loads((ground_out / "ground.json").read_text()) == list(range(200))
    assert set(read_summary(ground_out)["nodes"]) == {"sink"}
    assert set(read_summary(chaser_out)["nodes"]) == {"cam", "relay", "onboard"}


@pytest.mark.parametrize("victim", ["ground", "chaser"])
def test_kill_9_is_reported_and_the_survivor_flushes(tmp_path: Path, victim: str) -> None:
    g = write_graph(tmp_path, split_graph(count=100000, delay_s=0.01))
    outs = {m: tmp_path / m for m in ("chaser", "ground")}
    procs = {
        m: spawn("run", str(g), "--machine", m, "--out", str(outs[m])) for m in ("ground", "chaser")
    }
    survivor = "chaser" if victim == "ground" else "ground"
    try:
        partial = outs["ground"] / "ground.json.partial"
        deadline = time.monotonic() + 60
        while not (partial.exists() and len(partial.read_text().split()) > 20):
            assert time.monotonic() < deadline, "the split graph never started streaming"
            time.sleep(0.05)
        killed_at = time.time()
        os.kill(procs[victim].pid, signal.SIGKILL)
        procs[victim].wait(timeout=10)
        code = procs[survivor].wait(timeout=60)
        err = procs[survivor].stderr.read()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    assert code == 1, err
    s = read_summary(outs[survivor])
    assert s["status"] == "failed"
    vanished = [f for f in s["failures"] if "vanished" in f["message"]]
    assert vanished, s["failures"]
    lost = "sink" if victim == "ground" else "relay"
    assert f"node {lost!r}" in " ".join(f["message"] for f in vanished)
    assert vanished[0]["time"] - killed_at < 5.0  # the requirement: noticed within 5 s
    # the survivor's writer flushed what it had
    flushed = json.loads((outs[survivor] / f"{survivor}.json").read_text())
    assert len(flushed) > 20 and flushed == sorted(flushed)
