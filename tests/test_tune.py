"""`rvdslam tune`: an Optuna search whose trials are sweep points; resumable from its folder."""

from __future__ import annotations

import json
from pathlib import Path

from tests.conftest import rvdslam, write_graph
from tests.test_sweep import GRAPH, read_csv


def test_tune_searches_resumes_and_names_the_best_params(tmp_path: Path) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "tune"
    args = ("tune", str(graph), "--space", "cam.count=2:9", "--metric", "sink.seen")
    args += ("--maximize", "--out", str(out), "--quiet")
    res = rvdslam(*args, "--trials", "2")
    assert res.returncode == 0, res.stderr
    slugs = ("defaults", "trial-0000", "trial-0001")
    first = {s: (out / "points" / s / "summary.json").stat().st_mtime_ns for s in slugs}
    # resumed: the two finished trials and the defaults are not run again, one more trial is
    res = rvdslam(*args, "--trials", "3")
    assert res.returncode == 0, res.stderr
    for slug, mtime in first.items():
        assert (out / "points" / slug / "summary.json").stat().st_mtime_ns == mtime, slug
    rows = read_csv(out / "results.csv")
    assert [r["point"] for r in rows] == ["defaults", "trial-0000", "trial-0001", "trial-0002"]
    assert rows[0]["cam.count"] == "5"  # the graph's own value, read from the resolved graph
    for r in rows:  # the objective is the run's own figure: every frame seen
        assert r["status"] == "completed" and r["sink.seen"] == r["cam.count"]
    best = json.loads((out / "best.json").read_text())
    counts = [int(r["cam.count"]) for r in rows[1:]]
    assert best["value"] == max(counts) and best["params"] == {"cam.count": max(counts)}
    assert best["defaults_value"] == 5 and best["trials_finished"] == 3
    assert f"--set cam.count={max(counts)}" in best["command"]
    md = (out / "results.md").read_text()
    assert "Best of 3 trials (maximize)" in md and best["command"] in md
    assert (out / "plot_trials.png").stat().st_size > 1000
    assert (out / "plot_importance.png").stat().st_size > 1000
    assert best["command"] in res.stderr
    # an edited graph is another study: refused, nothing run, until --force
    graph.write_text(GRAPH.replace("count: 5", "count: 4"))
    res = rvdslam(*args, "--trials", "4")
    assert res.returncode == 2 and "holds another study (its graph differ)" in res.stderr
    assert not (out / "points" / "trial-0003").exists()


def test_tune_rejects_a_bad_space_before_running(tmp_path: Path) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "tune"
    base = ("tune", str(graph), "--metric", "sink.seen", "--out", str(out))
    res = rvdslam(*base, "--space", "cam.count=6:2")
    assert res.returncode == 2 and "need LOW < HIGH" in res.stderr, res.stderr
    res = rvdslam(*base, "--space", "cam.count=-3:2")  # the graph rejects the low end
    assert res.returncode == 2 and "cam" in res.stderr and "nothing was run" in res.stderr
    res = rvdslam("tune", str(graph), "--space", "cam.count=2:4", "--metric", "snk.seen")
    assert res.returncode == 2 and "no node named 'snk'" in res.stderr
    assert not (out / "points").exists()
