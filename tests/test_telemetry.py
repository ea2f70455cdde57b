"""Telemetry: statuses about once a second, the `rvdslam status` table, and `@telemetry` inputs."""

from __future__ import annotations

import json
import time
from pathlib import Path

from tests.conftest import read_summary, rvdslam, spawn, write_graph

GRAPH = """\
name: telemetry-test
mode: realtime
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 1500, rate_hz: 25}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
  watcher: {type: "tests.nodes:StatusRecorder", inputs: {status: "@telemetry", frames: cam/frames}}
"""


def test_status_table_and_telemetry_input(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = spawn("run", str(write_graph(tmp_path, GRAPH)), "--out", str(out))
    try:
        time.sleep(1.5)
        res = rvdslam("status", "--once", "--json", "--run", "telemetry-test", timeout=30)
        assert res.returncode == 0, res.stderr
        statuses = json.loads(res.stdout)
        assert {"cam", "sink", "watcher"} <= set(statuses)
        assert statuses["cam"]["run"].startswith("telemetry-test-")
        assert statuses["cam"]["state"] in ("running", "stopped")
        for key in ("in", "out", "rate_hz", "queue", "drops", "latency_ms", "error"):
            assert key in statuses["sink"]
        table = rvdslam("status", "--once", "--run", "telemetry-test", timeout=30)
        assert "sink" in table.stdout and "rate Hz" in table.stdout
        assert statuses["cam"]["run"] in table.stdout
        stop = rvdslam("ctl", "cam", "stop", "--run", "telemetry-test", timeout=30)
        assert stop.returncode == 0, stop.stderr
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seen = json.loads((out / "statuses.json").read_text())
    nodes = {n for n, _, _ in seen}
    assert {"cam", "sink"} <= nodes
    cam_out = [o for n, _, o in seen if n == "cam"]
    assert cam_out == sorted(cam_out) and cam_out[-1] > 0  # counters advance
    assert read_summary(out)["nodes"]["watcher"]["links"]["status"]["received"] == len(seen)


LATENCY_GRAPH = """\
name: latency-test
mode: realtime
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 60, rate_hz: 30}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
"""


def test_summary_reports_latency_percentiles(tmp_path: Path) -> None:
    """Every node that handled a captured frame reports p50 and p99 of its latency."""
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, LATENCY_GRAPH)), "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    sink = read_summary(out)["nodes"]["sink"]
    assert sink["in"] > 0
    assert 0 < sink["latency_p50_ms"] <= sink["latency_p99_ms"] <= sink["latency_max_ms"]
