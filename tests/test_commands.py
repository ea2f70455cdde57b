"""Domain commands through the real CLI: `rvdslam eval` on real ground truth, `rvdslam view`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.conftest import REPO, rvdslam

NOISE_M = 0.005  # alternating +-5 mm in x on every pose
OFFSET_M = 0.02  # plus a constant 2 cm in z


def perturbed_copy(gt: Path, out: Path) -> Path:
    lines = []
    for line in gt.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        v = np.array(line.split(), dtype=float)
        v[1] += NOISE_M * (-1) ** len(lines)
        v[3] += OFFSET_M
        lines.append(" ".join(f"{x:.9f}" for x in v))
    out.write_text("\n".join(lines) + "\n")
    return out


def test_eval_reports_ate_of_a_perturbed_copy(redkitchen: Path, tmp_path: Path) -> None:
    gt = redkitchen / "groundtruth.txt"
    est = perturbed_copy(gt, tmp_path / "est.txt")
    report_file = tmp_path / "out" / "report.json"
    res = rvdslam("eval", "--gt", str(gt), "--est", str(est), "--json", str(report_file))
    assert res.returncode == 0, res.stderr
    assert "50 of 50 ground-truth stamps matched" in res.stdout and "ATE" in res.stdout
    h = json.loads(report_file.read_text())["headline"]
    # SE(3) alignment removes the constant offset, not the alternating noise
    assert NOISE_M * 0.9 < h["ate_rmse_m"] <= NOISE_M + 1e-6
    # consecutive poses differ by 2 x 5 mm of noise: the per-frame RPE sees it all
    assert h["rpe_frame_trans_rmse_m"] == pytest.approx(2 * NOISE_M, rel=0.05)
    res = rvdslam(
        "eval",
        "--gt",
        str(gt),
        "--est",
        str(est),
        "--alignment",
        "none",
        "--json",
        str(report_file),
    )
    assert res.returncode == 0, res.stderr
    ate = json.loads(report_file.read_text())["headline"]["ate_rmse_m"]
    assert ate == pytest.approx(np.hypot(NOISE_M, OFFSET_M), rel=1e-6)


def test_eval_names_missing_and_bad_files(redkitchen: Path, tmp_path: Path) -> None:
    gt = redkitchen / "groundtruth.txt"
    missing = tmp_path / "nope.txt"
    res = rvdslam("eval", "--gt", str(gt), "--est", str(missing))
    assert res.returncode == 2 and f"--est {missing}: file not found" in res.stderr
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 2.0 3.0\n")
    res = rvdslam("eval", "--gt", str(gt), "--est", str(bad))
    assert res.returncode == 2 and f"{bad}:1: expected 8 numbers" in res.stderr
    far = tmp_path / "far.txt"
    far.write_text("1000.0 0 0 0 0 0 0 1\n")
    res = rvdslam("eval", "--gt", str(gt), "--est", str(far))
    assert res.returncode == 2 and "no timestamp within" in res.stderr
    res = rvdslam("eval", "--gt", str(gt))
    assert res.returncode == 2 and "give --gt and --est" in res.stderr
    res = rvdslam("eval", "--help")
    assert res.returncode == 0 and "usage: rvdslam eval" in res.stdout and "--gt-mesh" in res.stdout


def save_recording(path: Path, frames: int = 3) -> None:
    import rerun as rr

    rec = rr.RecordingStream("rvdslam-test")
    rec.save(path)
    for i in range(frames):
        rec.set_time("frame", sequence=i)
        rec.log("world/points", rr.Points3D(np.full((4, 3), float(i))))
    rec.flush()


def test_view_says_which_node_writes_the_recording(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    graph = {"name": "g", "nodes": {"cam": {"type": "scenario"}}}
    (run / "graph.yaml").write_text(yaml.safe_dump(graph))
    res = rvdslam("view", str(run))
    assert res.returncode == 2
    assert "no Rerun recording" in res.stderr and "no rerun_viewer node" in res.stderr
    graph["nodes"]["viewer"] = {"type": "rerun_viewer", "params": {"mode": "spawn"}}
    (run / "graph.yaml").write_text(yaml.safe_dump(graph))
    res = rvdslam("view", str(run))
    assert res.returncode == 2 and "viewer (mode spawn)" in res.stderr
    res = rvdslam("view", str(tmp_path / "missing"))
    assert res.returncode == 2 and "no such run folder" in res.stderr


def test_view_verifies_and_prints_a_saved_recording(tmp_path: Path) -> None:
    save_recording(tmp_path / "viewer.rrd")
    res = rvdslam("view", str(tmp_path), "--verify")
    assert res.returncode == 0, res.stderr
    assert "verified without error" in res.stdout + res.stderr
    res = rvdslam("view", str(tmp_path / "viewer.rrd"), "--print")
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("/world/points") >= 1 and "Points3D:positions" in res.stdout
    (tmp_path / "viewer.rrd").write_bytes(b"not a recording")
    res = rvdslam("view", str(tmp_path), "--verify")
    assert res.returncode != 0


def test_record_help_errors_and_a_short_recording(tmp_path: Path) -> None:
    res = rvdslam("record", "--help")
    assert (
        res.returncode == 0 and "--set NODE.KEY=VALUE" in res.stdout and "--out OUT" in res.stdout
    )
    res = rvdslam("record", "default", "--set", "camera.nope=1")
    assert res.returncode == 2
    assert "graphs/default.yaml" in res.stderr and ".record-" not in res.stderr
    assert "camera" in res.stderr and "nope" in res.stderr
    out = tmp_path / "run"
    res = rvdslam(
        "record",
        "default",
        "--only",
        "--set",
        "camera.frames=3",
        "--set",
        "camera.width=64",
        "--set",
        "camera.height=48",
        "--set",
        "tracker.voxel_size=0.01",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    depth = (out / "recording" / "depth.txt").read_text().splitlines()
    assert len([line for line in depth if not line.startswith("#")]) == 3
    assert not list((REPO / "graphs").glob(".*.record-*.yaml"))  # the temporary graph is gone
