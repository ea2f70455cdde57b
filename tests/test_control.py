"""Lifecycle commands over Zenoh, answered while a lossless link between processes is saturated."""

from __future__ import annotations

import json
import time
from pathlib import Path

from rvdslam.runtime.control import open_run, send_command
from tests.conftest import read_summary, rvdslam, spawn, write_graph

GRAPH = """\
name: ctl-test
mode: lossless
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 100000}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}, params: {delay_s: 0.02},
         process: consumer}
"""


def _wait_for(predicate, timeout: float = 30.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_pause_resume_reset_answered_while_saturated(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = spawn("run", str(write_graph(tmp_path, GRAPH)), "--out", str(out))
    try:
        partial = out / "seen.json.partial"
        _wait_for(lambda: partial.exists() and len(partial.read_text().split()) > 5, what="frames")
        session, run = open_run("ctl-test")

        def cmd(node: str, c: str) -> dict:
            # the deadline of one second is the requirement: no reply within it fails the test
            replies = send_command(node, c, run=run, timeout=1.0, session=session)
            assert len(replies) == 1, f"{c}: {replies}"
            return replies[0]

        def received() -> int:
            return cmd("sink", "status")["in"]

        # the link is saturated: the source is blocked on the full queue of a 50 Hz consumer
        status = cmd("cam", "status")
        assert status["state"] == "running"
        link = cmd("sink", "status")["links"]["frames"]
        assert link["queue"] >= link["capacity"] - 1  # full (one may be in the node's hands)
        assert cmd("sink", "pause")["state"] == "paused"
        time.sleep(0.3)
        before = received()
        time.sleep(0.5)
        assert received() == before  # paused: nothing taken
        assert cmd("sink", "resume")["state"] == "running"
        _wait_for(lambda: received() > before + 3, what="frames after resume")
        seen_before_reset = cmd("sink", "status")["in"]
        reply = cmd("sink", "reset")
        assert reply["applied"] and reply["ok"]
        assert cmd("sink", "status")["resets"] == 1
        # the CLI answers too
        res = rvdslam("ctl", "sink", "status", "--run", "ctl-test", timeout=20)
        assert res.returncode == 0 and json.loads(res.stdout)["node"] == "sink"
        assert json.loads(res.stdout)["run"] == run and run.startswith("ctl-test-")
        # stopping the source ends the stream: the graph drains and exits cleanly
        assert cmd("cam", "stop")["ok"]
        session.close()
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    s = read_summary(out)
    assert s["status"] == "completed"
    # reset cleared the sink's list: it holds only what came after it
    assert 0 < s["nodes"]["sink"]["summary"]["seen"] < s["nodes"]["sink"]["in"]
    assert s["nodes"]["sink"]["summary"]["seen"] <= s["nodes"]["sink"]["in"] - seen_before_reset


def test_ctl_without_a_run_says_what_to_do() -> None:
    res = rvdslam("ctl", "no-such-node", "pause", "--run", "no-such-graph", timeout=30)
    assert res.returncode == 1
    assert "no run matching 'no-such-graph' is active on this host" in res.stderr


STOP_GRAPH = """\
name: ctl-stop
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 100000}}
  relay: {type: "tests.nodes:Relay", inputs: {frames: cam/frames}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: relay/frames}, params: {delay_s: 0.01}}
"""


def test_stop_ends_a_processor_and_the_run_drains(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = spawn("run", str(write_graph(tmp_path, STOP_GRAPH)), "--out", str(out))
    try:
        partial = out / "seen.json.partial"
        _wait_for(lambda: partial.exists() and len(partial.read_text().split()) > 5, what="frames")
        session, run = open_run("ctl-stop")
        replies = send_command("relay", "stop", run=run, session=session, timeout=1.0)
        assert replies and replies[0]["ok"]
        # the relay finishes and ends its stream; the sink drains it; the source is told to stop
        _wait_for(
            lambda: (
                send_command("relay", "status", run=run, session=session)[0]["state"] == "stopped"
            ),
            what="relay stopped",
        )
        send_command("cam", "stop", run=run, session=session, timeout=1.0)
        session.close()
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    s = read_summary(out)
    assert s["nodes"]["relay"]["state"] == "stopped"
    assert s["nodes"]["sink"]["in"] == s["nodes"]["relay"]["outputs"]["frames"]
