"""Sweeps: every grid point runs as its own run, results are tabulated, restarts resume."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import pytest

from rvdslam.runtime.sweep import Sweep, flatten_summary, load_sweep_file, resolve_column
from tests.conftest import REPO, rvdslam, spawn, write_graph

GRAPH = """\
name: tiny
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 5, width: 32, height: 24}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
"""


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def summaries(out: Path) -> dict[str, int]:
    """Completed points -> mtime (ns) of their summary.json."""
    done = {}
    for s in (out / "points").glob("*/summary.json"):
        try:
            if json.loads(s.read_text())["status"] == "completed":
                done[s.parent.name] = s.stat().st_mtime_ns
        except (OSError, ValueError):
            pass
    return done


def test_grid_2x2_runs_every_point_and_writes_results(tmp_path: Path) -> None:
    write_graph(tmp_path, GRAPH)
    sweep_file = write_graph(
        tmp_path,
        """\
name: tiny-grid
graph: graph.yaml
set: [sink.path=frames.json]
grid: {cam.count: [3, 7], sink.delay_s: [0.0, 0.001]}
metrics: [sink.seen, cam.out, sink.drops]
""",
        "sweep.yaml",
    )
    out = tmp_path / "sweep"
    res = rvdslam("sweep", str(sweep_file), "--out", str(out))
    assert res.returncode == 0, res.stderr
    rows = read_csv(out / "results.csv")
    assert [(r["cam.count"], r["sink.delay_s"]) for r in rows] == [
        ("3", "0.0"),
        ("3", "0.001"),
        ("7", "0.0"),
        ("7", "0.001"),
    ]
    for r in rows:
        assert r["status"] == "completed" and r["exit_code"] == "0"
        n = int(r["cam.count"])
        assert int(r["sink.seen"]) == n and int(r["cam.out"]) == n and int(r["sink.in"]) == n
        assert int(r["sink.drops"]) == 0 and float(r["sink.rate_hz"]) > 0
        # each point is a full run folder with the fixed override and its grid values applied
        d = out / "points" / r["point"]
        assert json.loads((d / "frames.json").read_text()) == list(range(n))
    assert {r["point"] for r in rows} == {
        "count=3__delay_s=0",
        "count=3__delay_s=0.001",
        "count=7__delay_s=0",
        "count=7__delay_s=0.001",
    }
    md = (out / "results.md").read_text()
    assert "| cam.count | sink.delay_s | status | sink.seen | cam.out | sink.drops |" in md
    assert "| 7 | 0.001 | completed | 7 | 7 | 0 |" in md
    for metric in ("sink.seen", "cam.out", "sink.drops"):
        img = matplotlib.image.imread(out / f"plot_{metric}.png")
        assert img.shape[0] > 100 and img.shape[1] > 100
    assert "4 points: 4 completed" in res.stderr


def test_killed_sweep_resumes_without_redoing_finished_points(tmp_path: Path) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "sweep"
    args = ("sweep", str(graph), "--grid", "cam.count=3,4,5,6", "--set", "sink.delay_s=0.25")
    proc = spawn(*args, "--out", str(out), start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(summaries(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and the point it is running
        proc.communicate()
    before = summaries(out)
    assert 2 <= len(before) < 4, before
    res = rvdslam(*args, "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert f"{len(before)} done, {4 - len(before)} to run" in res.stderr
    after = summaries(out)
    assert len(after) == 4
    assert all(after[p] == mtime for p, mtime in before.items())  # finished points untouched
    rows = read_csv(out / "results.csv")
    assert [int(r["sink.seen"]) for r in rows] == [3, 4, 5, 6]
    # the killed point was rerun from an empty folder: every frame recorded once
    for r in rows:
        partial = (out / "points" / r["point"] / "seen.json.partial").read_text().split()
        assert partial == [str(i) for i in range(int(r["cam.count"]))]


def test_failed_point_is_recorded_kept_and_redone_on_request(tmp_path: Path) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "sweep"
    sweep = Sweep(graph, {"sink.fail_at": [-1, 2]}, ["cam.count=4"], out, ["sink.seen"])
    assert [p.slug for p in sweep.points()] == ["fail_at=-1", "fail_at=2"]
    rows = sweep.run(progress=False)
    assert [(r["status"], r["exit_code"], r["sink.seen"]) for r in rows] == [
        ("completed", 0, 4),
        ("failed", 1, 2),
    ]
    ok, bad = (out / "points" / p / "summary.json" for p in ("fail_at=-1", "fail_at=2"))
    t_ok, t_bad = ok.stat().st_mtime_ns, bad.stat().st_mtime_ns
    assert sweep.todo() == []  # a failure is a result: kept by default
    rows = sweep.run(progress=False)
    assert (ok.stat().st_mtime_ns, bad.stat().st_mtime_ns) == (t_ok, t_bad)
    assert [p.slug for p in sweep.todo(redo_failed=True)] == ["fail_at=2"]
    rows = sweep.run(progress=False, redo_failed=True)
    assert ok.stat().st_mtime_ns == t_ok and bad.stat().st_mtime_ns != t_bad
    assert [r["status"] for r in rows] == ["completed", "failed"]
    # the full command line (python -m rvdslam.runtime.sweep) lists what it would run
    res = subprocess.run(
        [sys.executable, "-m", "rvdslam.runtime.sweep", str(graph), "--grid", "sink.fail_at=-1,2"]
        + ["--set", "cam.count=4", "--out", str(out), "--dry-run", "--redo-failed"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[:2] == [
        "keep  completed    fail_at=-1",
        "run   failed       fail_at=2",
    ]
    # a changed fixed override makes every finished point stale
    changed = Sweep(graph, {"sink.fail_at": [-1, 2]}, ["cam.count=5"], out)
    changed.validate()
    assert [changed.state(p) for p in changed.points()] == ["stale", "stale"]
    assert len(changed.todo()) == 2


def test_bad_grid_param_is_rejected_before_anything_runs(tmp_path: Path) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "sweep"
    res = rvdslam("sweep", str(graph), "--grid", "sink.delay_ss=0,1", "--out", str(out))
    assert res.returncode == 2
    assert "sink.params.delay_ss" in res.stderr and "did you mean 'delay_s'" in res.stderr
    assert "nothing was run" in res.stderr
    # one good value and one out of range: still nothing runs
    res = rvdslam("sweep", str(graph), "--grid", "cam.count=3,-1", "--out", str(out))
    assert res.returncode == 2 and "cam.count=-1" in res.stderr
    assert not out.exists()


def test_sweep_file_errors_name_the_file_and_field(tmp_path: Path) -> None:
    write_graph(tmp_path, GRAPH)
    bad = write_graph(tmp_path, "graph: graph.yaml\ngird: {cam.count: [1]}\n", "s.yaml")
    res = rvdslam("sweep", str(bad))
    assert res.returncode == 2
    assert f"{bad}: gird: unknown key (did you mean 'grid'?)" in res.stderr
    bad.write_text("graph: graph.yaml\ngrid: {cam.count: [1]}\nmetrics: [snk.seen]\n")
    res = rvdslam("sweep", str(bad))
    assert res.returncode == 2 and "metrics: 'snk.seen': no node named 'snk'" in res.stderr
    bad.write_text("graph: nothere.yaml\ngrid: {cam.count: [1]}\n")
    res = rvdslam("sweep", str(bad))
    assert res.returncode == 2 and "graph: graph file not found" in res.stderr


def test_flatten_and_metric_columns() -> None:
    summary = {
        "metrics": {"eval": {"ate_rmse_m": 0.01}},
        "nodes": {
            "tracker": {"rate_hz": 30.5, "drops": 0, "in": 9, "out": 18, "summary": {"ok": True}},
            "eval": {"rate_hz": 1.0, "summary": {"headline": {"ate_rmse_m": 0.01, "x": None}}},
        },
        "processes": {"main": {"rss_peak_mb": 80.0}, "g": {"rss_peak_mb": 120.0}},
    }
    flat = flatten_summary(summary)
    assert flat["tracker.rate_hz"] == 30.5 and flat["tracker.out"] == 18
    assert flat["eval.ate_rmse_m"] == 0.01 and flat["eval.headline.x"] is None
    assert "tracker.ok" not in flat and flat["rss_peak_mb"] == 120.0
    cols = ["eval.headline.ate_rmse_m", "eval.trajectory.ate.rmse"]
    assert resolve_column("eval.ate_rmse_m", cols) == "eval.headline.ate_rmse_m"
    assert resolve_column("eval.nope", cols) is None


SHIPPED = sorted((REPO / "graphs").glob("sweep_*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_sweep_files_validate(path: Path) -> None:
    spec = load_sweep_file(path)
    sweep = Sweep.from_file(path)
    points = sweep.validate()  # every point's graph loads; metrics name real nodes
    assert len(points) == len(list(sweep.points())) >= 2
    assert spec["metrics"], f"{path.name}: name the metrics for the table and plots"
