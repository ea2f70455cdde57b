"""Sweep tables from point folders as runs leave them: the evaluator's metrics by default, in mm
and deg, and each failed point's cause (no runs: summaries written as the runtime writes them)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from rvdslam.runtime.sweep import Sweep
from rvdslam.runtime.sweep.cli import report_outcome
from rvdslam.runtime.sweep.executors import core_warning
from tests.conftest import write_graph
from tests.test_sweep import GRAPH, read_csv


def summary(status: str, metrics: dict, failures: list[str] = ()) -> dict:
    return {
        "status": status,
        "exit_code": 0 if status == "completed" else 1,
        "duration_s": 1.5,
        "failures": [{"time": 0.0, "message": m} for m in failures],
        "nodes": {"eval": {"rate_hz": 10.0, "in": 5, "out": 0, "summary": {"final": True}}},
        "metrics": metrics,
    }


def test_default_table_is_the_declared_metrics_in_mm_and_deg_with_causes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    graph = write_graph(tmp_path, GRAPH)
    sweep = Sweep(graph, {"cam.count": [3, 4, 5]}, out=tmp_path / "s")
    ok, bad, crashed = (sweep.point_dir(p) for p in sweep.points())
    for d in (ok, bad, crashed):
        d.mkdir(parents=True)
    good = {"eval": {"ate_rmse_m": 0.0123, "drift_rot_deg": 0.5, "lost_fraction": 0.0}}
    (ok / "summary.json").write_text(json.dumps(summary("completed", good)))
    none = {"eval": dict.fromkeys(good["eval"])}
    error = "Traceback (most recent call last):\n  ...\nValueError: inf in groundtruth.txt line 3"
    fails = ["tracker: lost", f"node 'eval' failed:\n{error}"]
    (bad / "summary.json").write_text(json.dumps(summary("failed", none, fails)))
    (crashed / "output.log").write_text("Traceback (most recent call last):\nMemoryError: boom\n\n")
    rows = sweep.write_results()
    md = (tmp_path / "s" / "results.md").read_text()
    head = "| cam.count | status | eval.ate_rmse_mm | eval.drift_rot_deg | eval.lost_fraction |"
    assert head in md
    assert "| 3 | completed | 12.3 | 0.5 | 0 |" in md
    assert (
        "- `count=4` (failed): node 'eval' failed: ValueError: inf in groundtruth.txt line 3" in md
    )
    assert "- `count=5` (crashed): MemoryError: boom" in md
    assert "count=3" not in md.split("Failed points:")[1]
    csv_rows = read_csv(tmp_path / "s" / "results.csv")  # SI units kept in the CSV
    assert csv_rows[0]["eval.ate_rmse_m"] == "0.0123" and csv_rows[1]["cause"].startswith(
        "node 'eval'"
    )
    assert (tmp_path / "s" / "plot_eval.ate_rmse_m.png").exists()
    assert report_outcome(rows, sweep.out, redo=False) == 1
    err = capsys.readouterr().err
    assert "3 points: 1 completed, 1 failed, 1 crashed" in err
    assert "count=5: crashed: MemoryError: boom" in err


def test_jobs_over_the_cores_warns() -> None:
    cores = os.cpu_count() or 1
    assert core_warning(cores) is None
    warning = core_warning(cores + 1)
    assert warning and f"{cores} cores" in warning
