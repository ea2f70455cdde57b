"""Runs end cleanly: on Ctrl-C and SIGTERM every writer flushes; a failing node is reported."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import read_summary, rvdslam, spawn, write_graph

LONG = """\
name: lifecycle
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 100000}}
  a: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}, params: {path: a.json, delay_s: 0.005}}
  b: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}, params: {path: b.json}, process: other}
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_cleanly_and_flushes(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "run"
    proc = spawn("run", str(write_graph(tmp_path, LONG)), "--out", str(out))
    try:
        partial = out / "a.json.partial"
        deadline = time.monotonic() + 60
        while not (partial.exists() and len(partial.read_text().split()) > 20):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(sig)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 130
    s = read_summary(out)
    assert s["status"] == "interrupted"
    a = json.loads((out / "a.json").read_text())
    b = json.loads((out / "b.json").read_text())
    assert a == list(range(len(a))) and len(a) > 20  # in order, nothing lost before the stop
    assert b == list(range(len(b)))
    assert len(b) == len(a) == s["nodes"]["cam"]["out"]  # the graph drained what was sent
    assert all(n["state"] == "stopped" for n in s["nodes"].values())


def test_failing_node_reports_traceback_and_keeps_outputs(tmp_path: Path) -> None:
    g = LONG.replace("count: 100000", "count: 200").replace(
        "params: {path: a.json, delay_s: 0.005}", "params: {path: a.json, fail_at: 50}"
    )
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, g)), "--out", str(out))
    assert res.returncode == 1
    assert "deliberate failure at frame 50" in res.stderr
    assert "Traceback" in res.stderr
    s = read_summary(out)
    assert s["status"] == "failed"
    assert s["nodes"]["a"]["state"] == "error"
    assert "RuntimeError: deliberate failure at frame 50" in s["nodes"]["a"]["traceback"]
    # outputs produced so far are kept: a's partial log, b's file
    assert (out / "a.json.partial").read_text().split() == [str(i) for i in range(50)]
    b = json.loads((out / "b.json").read_text())
    assert b == list(range(len(b))) and len(b) >= 50


def test_node_refusing_its_input_is_a_usage_error(tmp_path: Path) -> None:
    g = """\
nodes:
  cam: {type: tum_reader, params: {path: /nonexistent/recording}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
"""
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, g)), "--out", str(out))
    assert res.returncode == 2
    assert "node 'cam' (tum_reader)" in res.stderr and "/nonexistent/recording" in res.stderr
    assert "Traceback" not in res.stderr
    s = read_summary(out)
    assert s["status"] == "failed" and s["exit_code"] == 2
