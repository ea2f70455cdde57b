"""The evaluator sink and `evaluate_files` (what `rvdslam eval` runs), on real trajectories."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from rvdslam.nodes.lib import evaluate, metrics, se3, tum
from rvdslam.nodes.lib.messages import Mesh, Pose
from rvdslam.nodes.sinks.evaluator import Evaluator
from rvdslam.runtime.node import NodeContext
from rvdslam.runtime.registry import resolve
from tests.conftest import REDKITCHEN

GT = REDKITCHEN / "groundtruth.txt"
# the estimate's map frame, seen from the ground truth's frame
T_MAP_GT = se3.make(
    Rotation.from_euler("xyz", [10, 40, -25], degrees=True).as_matrix(), [0.3, -0.5, 1.0]
)


def estimate(gt: np.ndarray, noise_m: float = 0.004, seed: int = 0) -> np.ndarray:
    """gt in the map frame, with a growing drift and position noise (no noise: exact)."""
    rng = np.random.default_rng(seed)
    n = len(gt)
    out = []
    for k, T in enumerate(gt):
        drift = se3.exp(np.r_[0.02 * k / n, 0, 0, 0, 0, np.radians(1.0) * k / n])
        P = T_MAP_GT @ drift @ T
        P[:3, 3] += rng.normal(0, noise_m, 3)
        out.append(P)
    return np.array(out)


def sphere_ply(
    path: Path, radius: float, T: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=80)
    m.transform(np.eye(4) if T is None else T)
    o3d.io.write_triangle_mesh(str(path), m)
    return np.asarray(m.vertices).copy(), np.asarray(m.triangles).copy()


def feed(node: Evaluator, stamps, est, gt, lost=()) -> None:
    for k, (t, P) in enumerate(zip(stamps, est, strict=True)):
        node.process(
            "poses",
            Pose(
                seq=k,
                stamp=float(t),
                T=P,
                gt_pose=None if gt is None else gt[k],
                tracking_ok=k not in lost,
            ),
        )


def test_registered_as_evaluator() -> None:
    assert resolve("evaluator") is Evaluator
    assert Evaluator.required() == ("poses",)


def test_live_and_final_figures(tmp_path: Path) -> None:
    stamps, gt = tum.read_trajectory(GT)
    est = estimate(gt)
    node = Evaluator(context=NodeContext(name="eval", out_dir=tmp_path), rpe_delta_s=0.5)
    feed(node, stamps[:10], est[:10], gt[:10], lost=(3, 4))
    live = node.summary()
    assert live["final"] is False and live["poses"] == 10 and live["poses_with_gt"] == 10
    assert live["lost_fraction"] == pytest.approx(0.2)
    t_err, r_err = metrics.relative_errors(gt, est, np.array([[8, 9], [0, 9]]))
    assert live["last_step_trans_m"] == pytest.approx(t_err[0], abs=1e-12)
    assert live["since_first_rot_deg"] == pytest.approx(r_err[1], abs=1e-12)

    feed(node, stamps[10:], est[10:], gt[10:])
    node.finish()
    s = node.summary()
    assert s["final"] and s["ground_truth"] and s["poses"] == len(gt) and s["meshes"] == 0
    h = s["headline"]
    assert h["lost_fraction"] == pytest.approx(2 / len(gt))
    # the same figures as evo on the same poses
    r, e = (
        PoseTrajectory3D(poses_se3=list(gt), timestamps=stamps),
        PoseTrajectory3D(poses_se3=list(est), timestamps=stamps),
    )
    e.align(r)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    assert h["ate_rmse_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-9
    )
    assert 0.003 < h["ate_rmse_m"] < 0.02
    assert h["drift_rot_deg"] == pytest.approx(metrics.end_drift(gt, est).rot_deg, abs=1e-12)
    assert s["trajectory"]["rpe_second"]["pairs"] == 3  # 50 frames at 30 Hz, 0.5 s = 15 frames
    assert h["accuracy_median_m"] is None and h["completeness"] is None
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["headline"] == h


def test_without_ground_truth_says_so(tmp_path: Path) -> None:
    stamps, gt = tum.read_trajectory(GT)
    node = Evaluator(context=NodeContext(out_dir=tmp_path))
    assert node.summary() == {"final": False, "poses": 0, "poses_with_gt": 0, "meshes": 0}
    feed(node, stamps, estimate(gt), None)
    node.process("mesh", Mesh(vertices=np.zeros((3, 3)), triangles=np.array([[0, 1, 2]])))
    node.finish()
    s = node.summary()
    assert s["ground_truth"] is False
    assert all(v is None for k, v in s["headline"].items() if k != "lost_fraction")
    assert any("no ground truth" in n for n in s["notes"])
    assert any("no gt_mesh" in n for n in s["notes"])
    assert "no pose received" not in s["notes"]  # it was there whenever nothing had reset
    assert json.loads((tmp_path / "metrics.json").read_text())["ground_truth"] is False
    empty = Evaluator(context=NodeContext(out_dir=tmp_path), path="")
    empty.finish()
    assert empty.summary()["notes"] == ["no pose received"]


@pytest.mark.parametrize("how,method", [("origin", "origin"), ("trajectory", "se3")])
def test_mesh_is_aligned_with_the_trajectory(tmp_path: Path, how: str, method: str) -> None:
    """Ground truth: a 0.3 m sphere; estimate: a 0.302 m sphere in the map frame."""
    stamps, gt = tum.read_trajectory(GT)
    est = np.array([T_MAP_GT @ T for T in gt])  # exact trajectory, other frame
    sphere_ply(tmp_path / "gt.ply", 0.3)
    v, f = sphere_ply(tmp_path / "est.ply", 0.302, T_MAP_GT)
    node = Evaluator(
        context=NodeContext(out_dir=tmp_path), gt_mesh="gt.ply", samples=4000, mesh_alignment=how
    )
    feed(node, stamps, est, gt)
    node.process("mesh", Mesh(vertices=v * 2, triangles=f))  # an older mesh: replaced
    node.process("mesh", Mesh(vertices=v, triangles=f))
    node.finish()
    s = node.summary()
    assert s["meshes"] == 2 and s["headline"]["ate_rmse_m"] < 1e-9
    assert s["headline"]["accuracy_median_m"] == pytest.approx(0.002, abs=2e-4)
    assert s["headline"]["completeness"] == 1.0  # tolerance 5 mm > 2 mm gap
    assert s["reconstruction"]["mesh_alignment"] == method


def test_missing_gt_mesh_is_a_clear_error_after_writing_the_rest(tmp_path: Path, caplog) -> None:
    # the mesh is looked for at the end (a source of the same run may write it), then it fails;
    # a warning at the first pose already says it is nowhere yet
    node = Evaluator(context=NodeContext(out_dir=tmp_path), gt_mesh="nope.ply")
    node.process("poses", Pose(seq=0, stamp=0.0, T=np.eye(4), gt_pose=np.eye(4)))
    assert "gt_mesh 'nope.ply' not found" in caplog.text
    with pytest.raises(FileNotFoundError, match="nope.ply"):
        node.finish()
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["poses"] == 1 and any("nope.ply" in n for n in written["notes"])


def test_evaluate_files_and_report(tmp_path: Path) -> None:
    stamps, gt = tum.read_trajectory(GT)
    est = estimate(gt, seed=4)
    keep = np.r_[0:20, 23:50]  # three estimates missing, stamps jittered by 3 ms
    tum.write_trajectory(tmp_path / "traj.txt", stamps[keep] + 0.003, est[keep])
    sphere_ply(tmp_path / "gt.ply", 0.3)
    sphere_ply(tmp_path / "mesh.ply", 0.303, T_MAP_GT)
    rep = evaluate.evaluate_files(
        GT, tmp_path / "traj.txt", tmp_path / "mesh.ply", tmp_path / "gt.ply", 0.01, samples=4000
    )
    tr = rep["trajectory"]
    assert (tr["matched"], tr["gt_poses"], tr["est_poses"]) == (47, 50, 47)
    # against evo reading the same files
    from evo.tools import file_interface

    r, e = evo_sync.associate_trajectories(
        file_interface.read_tum_trajectory_file(str(GT)),
        file_interface.read_tum_trajectory_file(str(tmp_path / "traj.txt")),
        max_diff=0.01,
    )
    e = copy.deepcopy(e)
    e.align(r)
    for relation, key in (
        (evo_metrics.PoseRelation.translation_part, "rpe_frame_trans_rmse_m"),
        (evo_metrics.PoseRelation.rotation_angle_deg, "rpe_frame_rot_rmse_deg"),
    ):
        m = evo_metrics.RPE(relation, 1, evo_metrics.Unit.frames)
        m.process_data((r, e))
        assert rep["headline"][key] == pytest.approx(
            m.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6
        )
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    assert rep["headline"]["ate_rmse_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6
    )
    # the mesh went through the ATE alignment; on this short drifting trajectory that
    # alignment is off by about a degree, which is 1 cm at the sphere 1.2 m away
    assert 0.003 < rep["headline"]["accuracy_median_m"] < 0.03
    json.dumps(rep)  # JSON-able as it is

    text = evaluate.format_report(rep)
    assert "ATE" in text and "RPE per 1 frame (rot)" in text and "completeness" in text
    assert f"{1000 * rep['headline']['ate_rmse_m']:.2f}" in text

    tum.write_trajectory(tmp_path / "exact.txt", stamps, np.array([T_MAP_GT @ T for T in gt]))
    exact = evaluate.evaluate_files(
        GT, tmp_path / "exact.txt", tmp_path / "mesh.ply", tmp_path / "gt.ply", samples=4000
    )
    assert exact["headline"]["ate_rmse_m"] < 1e-5  # TUM files keep 9 decimals
    assert exact["headline"]["accuracy_median_m"] == pytest.approx(0.003, abs=2e-4)
    assert exact["headline"]["completeness"] == 1.0

    only_traj = evaluate.evaluate_files(GT, tmp_path / "traj.txt", None, tmp_path / "gt.ply", 0.01)
    assert "reconstruction" not in only_traj and only_traj["notes"]
    mesh_only = evaluate.evaluate_files(
        None, None, tmp_path / "gt.ply", tmp_path / "gt.ply", samples=2000
    )
    assert mesh_only["headline"]["accuracy_p95_m"] < 1e-6
    assert mesh_only["reconstruction"]["mesh_alignment"] == "none"
    with pytest.raises(ValueError, match="no timestamp"):
        evaluate.evaluate_files(GT, tmp_path / "traj.txt", max_gap_s=1e-4, mesh=None, gt_mesh=None)


def test_a_tracker_reset_leaves_a_note_in_metrics_json(tmp_path: Path) -> None:
    stamps, gt = tum.read_trajectory(GT)
    est = estimate(gt)
    est = np.array([np.linalg.inv(est[0]) @ T for T in est])  # starts at the origin, as trackers
    est[20:] = np.array([np.linalg.inv(est[20]) @ T for T in est[20:]])  # a reset at pose 20
    est[0] = est[20] = np.eye(4)  # a (re-)initialised tracker emits exactly the identity
    node = Evaluator(context=NodeContext(out_dir=tmp_path))
    feed(node, stamps, est, gt)
    node.finish()
    report = json.loads((tmp_path / "metrics.json").read_text())
    assert report["restarts"] == [pytest.approx(stamps[20])]
    (note,) = [n for n in report["notes"] if "restarted at the origin" in n]
    assert "1 time(s)" in note and f"t = {stamps[20]:.3f} s" in note
    clean = Evaluator(context=NodeContext(out_dir=tmp_path), path="")
    feed(clean, stamps, estimate(gt), gt)
    clean.finish()
    assert "restarts" not in clean.summary()
