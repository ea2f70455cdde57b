"""The main job end to end (shortened with --set), and every shipped graph validates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import yaml

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.lib import tum
from rvdslam.runtime.graph import load_graph
from tests.conftest import REPO, read_summary, rvdslam

GRAPHS = sorted(p for p in (REPO / "graphs").glob("*.yaml") if not p.name.startswith("sweep_"))


def missing_backend(path: Path) -> str | None:
    """The sensor backend a graph's node needs and this machine lacks (live graphs), if any."""
    types = {n.get("type") for n in yaml.safe_load(path.read_text())["nodes"].values()}
    return next((t for t in sorted(types) if t in backends.missing()), None)


@pytest.mark.parametrize("path", GRAPHS, ids=[p.stem for p in GRAPHS])
def test_shipped_graph_validates(path: Path) -> None:
    if (kind := missing_backend(path)) is not None:  # its install message: tests/test_kinect2.py
        pytest.skip(f"{path.name} needs the {kind} backend, not installed here")
    graph = load_graph(path)
    assert graph.nodes


def test_default_graph_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # a 6 degree arc at 2 deg/s: 45 frames of the reference scenario
    res = rvdslam("run", "graphs/default.yaml", "--set", "camera.duration_deg=6", "--out", str(out))
    assert res.returncode == 0, res.stderr
    s = read_summary(out)
    assert s["status"] == "completed" and not s["failures"]
    assert {n["state"] for n in s["nodes"].values()} == {"stopped"}
    assert s["nodes"]["camera"]["out"] == 45
    assert s["nodes"]["graph"]["links"]["frames"]["received"] == 45
    assert s["nodes"]["mapper"]["links"]["keyframes"]["received"] >= 2  # first and last
    # the key-frame TSDF meshes; the tracker's own mesh has no reader, so it is not extracted
    assert s["nodes"]["tracker"]["summary"]["meshes_emitted"] == 0
    # the tracker and the mapper free their volumes in `close`; their figures stay
    assert s["nodes"]["tracker"]["summary"]["voxel_memory_mb"] > 0
    assert s["nodes"]["mapper"]["summary"]["active_blocks"] > 0
    stamps, poses = tum.read_trajectory(out / "trajectory.txt")
    gt_stamps, gt = tum.read_trajectory(out / "groundtruth.txt")
    assert len(stamps) == 45 and np.array_equal(stamps, gt_stamps)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)  # starts at the map origin
    odo_stamps, _ = tum.read_trajectory(out / "odometry.txt")  # the tracker's own, beside it
    assert np.array_equal(odo_stamps, stamps)
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(mesh.triangles) > 1000
    m = s["metrics"]["eval"]
    print({k: m[k] for k in ("ate_rmse_m", "drift_rot_deg", "accuracy_median_m", "completeness")})
    # frame-to-model tracking and the pose graph over 6 degrees: 2.1 mm measured (odometry
    # 1.4 mm); 10 mm is a failed alignment, not noise
    assert m["ate_rmse_m"] < 0.01
    assert s["metrics"]["eval_odometry"]["ate_rmse_m"] < 0.01
    assert m["accuracy_median_m"] < 0.01
    assert (out / "graph.yaml").exists() and (out / "metrics.json").exists()
