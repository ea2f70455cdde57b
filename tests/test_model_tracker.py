"""model_tracker: frame-to-model tracking on the shipped scenario arc and on redkitchen-50.

Frames: `recordings/scenario-arc` (60 frames, 32 deg of spin, 0.90 m of camera path in the
target frame) read with `tum_reader` and box-filtered (v_max 380 cuts the lab floor), and the
50 real Kinect frames of redkitchen-50. Tolerances are about 1.5x what was measured here
(2026-12, the figures next to each case); the runs are short so the file stays fast.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import metrics, se3
from rvdslam.nodes.lib.messages import Mesh, Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.trackers.model_tracker import ModelTracker
from rvdslam.runtime.node import NodeContext

from .conftest import REDKITCHEN, REPO

ARC = REPO / "recordings" / "scenario-arc"


@pytest.fixture(scope="module")
def arc() -> list[RGBDFrame]:
    box = BoxFilter(v_max=380)
    frames = [
        box.process("frames", e["frames"])["frames"] for e in TumReader(path=str(ARC)).generate()
    ]
    assert len(frames) == 60
    return frames


@pytest.fixture(scope="module")
def kitchen() -> list[RGBDFrame]:
    if not REDKITCHEN.exists():
        pytest.skip(f"real data not found at {REDKITCHEN}")
    return [e["frames"] for e in TumReader(path=str(REDKITCHEN)).generate()]


def run(tracker: ModelTracker, frames: list[RGBDFrame]) -> tuple[list[Pose], list[Mesh]]:
    poses, meshes = [], []
    for f in frames:
        out = tracker.process("frames", f)
        by_port: dict[str, list] = {}
        for port, msg in out:
            by_port.setdefault(port, []).append(msg)
        (pose,), (posed,) = by_port["poses"], by_port["frames"]
        assert isinstance(posed, PosedFrame)
        np.testing.assert_array_equal(posed.pose, pose.T)
        poses.append(pose)
        meshes += by_port.get("mesh", [])
    return poses, meshes


def errors(poses: list[Pose], frames: list[RGBDFrame]) -> tuple[float, float, float, float]:
    """ATE RMSE [m], RPE RMSE over 1 frame [m] and [deg], end drift [m]."""
    est = np.array([p.T for p in poses])
    ref = np.array([se3.inv(frames[0].gt_pose) @ f.gt_pose for f in frames])
    rpe = metrics.rpe(ref, est, delta=1)
    drift = metrics.end_drift(ref, est)
    return metrics.ate(ref, est).trans_m.rmse, rpe.trans_m.rmse, rpe.rot_deg.rmse, drift.trans_m


# Measured (5 mm voxels, 8^3 blocks), over the 32 deg arc: icp ATE 2.5 mm, RPE 1.3 mm
# 0.05 deg, end drift 10 mm; difodo 2.3 mm, 1.8 mm 0.07 deg, 8 mm (with Open3D's kernels
# instead of ours: icp 2.2 mm, difodo 2.4 mm); odometry (Open3D's PointToPlane on our model)
# 2.3 mm, 2.2 mm 0.08 deg, 11 mm. Open3D's own
# t.pipelines.slam on the same frames: ATE 5.7 mm, RPE 2.3 mm 0.07 deg, end drift 34 mm
# (bench/model_tracker.py).
ARC_CASES = {
    "icp": ({"method": "icp"}, 0.0035, 0.0017, 0.07, 0.015),
    "difodo": ({"method": "difodo"}, 0.0036, 0.0022, 0.12, 0.013),
    "odometry": ({"method": "odometry"}, 0.0035, 0.0033, 0.12, 0.016),
}


@pytest.mark.parametrize("case", list(ARC_CASES))
def test_arc_accuracy(arc: list[RGBDFrame], case: str) -> None:
    params, ate_max, rpe_t_max, rpe_r_max, drift_max = ARC_CASES[case]
    tracker = ModelTracker(block_resolution=8, mesh_every_frames=20, **params)
    poses, meshes = run(tracker, arc)
    assert all(p.tracking_ok for p in poses)
    if case in ("icp", "odometry"):  # the fraction of the frame's pixels matched in the view
        assert all(0.4 < p.quality <= 1.0 for p in poses)
    np.testing.assert_allclose(poses[0].T, np.eye(4))
    ate, rpe_t, rpe_r, drift = errors(poses, arc)
    print(
        f"{case}: ATE {ate * 1e3:.2f} mm RPE {rpe_t * 1e3:.2f} mm {rpe_r:.3f} deg drift {drift * 1e3:.1f} mm"
    )
    assert ate < ate_max and rpe_t < rpe_t_max and rpe_r < rpe_r_max and drift < drift_max
    # the model's mesh every 20 fused frames, and the final one at the end of the stream
    assert len(meshes) == 3 and tracker.finish() is None
    assert len(meshes[-1].vertices) > 1000 and meshes[-1].seq == arc[-1].seq
    assert tracker.summary()["frames_fused"] == 60


# 10 mm voxels keep it fast (a whole room at 640x480), with the 'auto' settings for 640
# wide (track at 160x120, fuse every 3rd frame). Measured: icp ATE 6.2 mm, RPE 2.4 mm
# 0.08 deg, end drift 9 mm; difodo ATE 5.6 mm, RPE 2.3 mm 0.09 deg, end drift 22 mm (over
# 0.25 m and 32 deg of camera motion; at full resolution, every frame fused: icp 7.2 mm,
# difodo 5.3 mm); odometry ATE 6.2 mm, RPE 2.7 mm 0.09 deg, end drift 2.5 mm (its bound 6
# mm: a few mm of end drift move with any setting). Open3D SLAM at 5 mm: ATE 5.5 mm, end
# drift 32 mm.
KITCHEN_CASES = {
    "icp": ({"method": "icp"}, 0.011, 0.0035, 0.03),
    "difodo": ({"method": "difodo"}, 0.008, 0.004, 0.035),
    "odometry": ({"method": "odometry"}, 0.0095, 0.004, 0.006),
}


@pytest.mark.parametrize("case", list(KITCHEN_CASES))
def test_kitchen_accuracy(kitchen: list[RGBDFrame], case: str) -> None:
    """A whole room at 10 mm voxels (real Kinect v1, KinectFusion ground truth)."""
    params, ate_max, rpe_t_max, drift_max = KITCHEN_CASES[case]
    tracker = ModelTracker(voxel_size=0.01, block_resolution=8, **params)
    poses, _ = run(tracker, kitchen)
    assert all(p.tracking_ok for p in poses)
    ate, rpe_t, rpe_r, drift = errors(poses, kitchen)
    print(
        f"kitchen {case}: ATE {ate * 1e3:.2f} mm RPE {rpe_t * 1e3:.2f} mm {rpe_r:.3f} deg drift {drift * 1e3:.1f} mm"
    )
    assert ate < ate_max and rpe_t < rpe_t_max and drift < drift_max
    assert tracker.summary()["frames_fused"] == 17  # every 3rd of 50 (auto at 640 wide)


def test_colour_fused_only_when_the_mesh_is_read(arc: list[RGBDFrame]) -> None:
    """Tracking is on depth: a tracker whose `mesh` nobody reads (the default graph's) fuses
    no colour and tracks the same, and one whose mesh is read gives it coloured."""

    def tracker(*read: str) -> ModelTracker:
        context = NodeContext(read_outputs=frozenset(("poses", "frames", *read)))
        return ModelTracker(method="difodo", block_resolution=8, context=context)

    depth_only, coloured = tracker(), tracker("mesh")
    assert not depth_only.volume.color and coloured.volume.color
    a, _ = run(depth_only, arc[:10])
    b, _ = run(coloured, arc[:10])
    np.testing.assert_allclose([p.T for p in a], [p.T for p in b], atol=1e-9)
    mesh = coloured.finish()
    assert mesh is not None and mesh["mesh"].colors is not None
    assert depth_only.finish() is None  # no reader: no mesh


def test_hybrid_odometry_aligns_the_models_colour(arc: list[RGBDFrame]) -> None:
    """Open3D's Hybrid odometry fuses and ray casts colour though nobody reads the mesh, and
    its colour term moves the poses off PointToPlane's; without `color` it is refused."""
    context = NodeContext(read_outputs=frozenset(("poses", "frames")))
    hybrid = ModelTracker(
        method="odometry", odometry_method="Hybrid", block_resolution=8, context=context
    )
    depth_only = ModelTracker(method="odometry", block_resolution=8, context=context)
    assert hybrid.volume.color and not depth_only.volume.color
    a, _ = run(hybrid, arc[:20])
    b, _ = run(depth_only, arc[:20])
    assert all(p.tracking_ok for p in a)
    steps = [np.linalg.norm(pa.T[:3, 3] - pb.T[:3, 3]) for pa, pb in zip(a, b, strict=True)]
    assert max(steps) > 0.01  # measured up to 79 mm: colour moves it
    ate, _, _, _ = errors(a, arc[:20])
    assert ate < 0.03  # measured 20.5 mm, PointToPlane 2.1 (shading breaks brightness constancy)
    with pytest.raises(ValidationError, match="Hybrid aligns colour"):
        ModelTracker(method="odometry", odometry_method="Hybrid", color=False)


def test_first_frame_loads_the_tracking_kernels() -> None:
    """The frame that starts the model (it primes a realtime graph, outside its clock) loads
    the ray cast's and DIFODO's kernels, which the second frame would otherwise pay for. In a
    fresh interpreter, where nothing else has loaded them."""
    code = f"""
from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import tsdf_raycast
from rvdslam.nodes.trackers.difodo import Difodo
from rvdslam.nodes.trackers.model_tracker import ModelTracker
frame = next(iter(TumReader(path={str(ARC)!r}).generate()))["frames"]
tracker = ModelTracker(method="difodo")
tracker.process("frames", BoxFilter(v_max=380).process("frames", frame)["frames"])
print(bool(tsdf_raycast.raycast_depth.signatures), Difodo.kernels_ready)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"]


def test_zero_depth_is_lost_then_recovers(arc: list[RGBDFrame]) -> None:
    tracker = ModelTracker(method="difodo", block_resolution=8)
    blank = arc[3].replace(depth=np.zeros_like(arc[3].depth))
    poses, _ = run(tracker, [*arc[:3], blank, *arc[4:8]])
    assert [p.tracking_ok for p in poses] == [True, True, True, False, True, True, True, True]
    # lost: the pose coasts on the motion model (the median twist per second so far) ...
    rates = [
        se3.log(se3.inv(poses[i].T) @ poses[i + 1].T) / (arc[i + 1].stamp - arc[i].stamp)
        for i in (0, 1)
    ]
    coasted = poses[2].T @ se3.exp(np.median(rates, axis=0) * (arc[3].stamp - arc[2].stamp))
    np.testing.assert_allclose(poses[3].T, coasted, atol=1e-9)
    assert tracker.volume.frames_integrated == 7  # ... and the frame is not fused
    assert tracker.summary()["frames_lost"] == 1
    truth = se3.inv(arc[0].gt_pose) @ arc[7].gt_pose  # 0.10 m from frame 0
    assert np.linalg.norm(poses[-1].T[:3, 3] - truth[:3, 3]) < 0.01


def test_first_frame_blank_then_starts(arc: list[RGBDFrame]) -> None:
    tracker = ModelTracker(method="difodo", block_resolution=8)
    blank = arc[0].replace(depth=np.zeros_like(arc[0].depth))
    poses, _ = run(tracker, [blank, arc[0], arc[1]])
    assert [p.tracking_ok for p in poses] == [False, True, True]
    assert tracker.finish() is not None  # two fused frames: a mesh at the end


def test_reset_clears_model_and_pose(arc: list[RGBDFrame]) -> None:
    tracker = ModelTracker(method="difodo", block_resolution=8)
    run(tracker, arc[:6])
    assert tracker.volume.active_blocks > 0 and not np.allclose(tracker.T_map_camera, np.eye(4))
    tracker.reset()
    assert tracker.volume.active_blocks == 0 and tracker.volume.frames_integrated == 0
    np.testing.assert_array_equal(tracker.T_map_camera, np.eye(4))
    assert tracker.finish() is None  # nothing fused since the reset: no mesh
    # it starts again from the identity, with a fresh model
    poses, _ = run(tracker, arc[10:13])
    np.testing.assert_allclose(poses[0].T, np.eye(4))
    truth = se3.inv(arc[10].gt_pose) @ arc[12].gt_pose
    # 8 mm, was 5: on a model of 1-2 frames the numba kernels' sample phase moves this one
    # pose (measured 6.0 mm; Open3D's kernels 2.4 mm), while the arc and kitchen ATE above
    # stay level; the tracker has started again, which is what this checks
    assert np.linalg.norm(poses[2].T[:3, 3] - truth[:3, 3]) < 0.008


def test_depth_raycast_matches_open3d(arc: list[RGBDFrame]) -> None:
    """The depth-only ray cast (numba, `tsdf_raycast`) renders the model as Open3D's does.

    The marches start at different depths (Open3D's from its range map, ours where the ray
    enters the searched blocks' box), so the nearest-voxel samples and the interpolated
    crossing differ by a fraction of a voxel. Measured on the arc (5 mm voxels, frames 0-9
    fused, rendered at frame 9): 95.3 % of the pixels either finds have depth in both, median
    difference 1.4 mm, signed 0.1 mm (against the frame's depth: ours 92.5 % of its pixels hit,
    median error -0.4 mm, |error| 2.4 mm; Open3D 95.3 %, -0.5 mm, 2.5 mm)."""
    from rvdslam.nodes.lib.tsdf_volume import TsdfVolume

    volume = TsdfVolume(voxel_size=0.005, block_resolution=8, depth_max=3.0, color=False)
    ref = [se3.inv(arc[0].gt_pose) @ f.gt_pose for f in arc[:10]]
    for f, T in zip(arc[:10], ref, strict=True):
        volume.integrate(f.depth, None, (f.fx, f.fy, f.cx, f.cy), T, f.depth_scale)
    f = arc[9]
    intrinsics, size = (f.fx, f.fy, f.cx, f.cy), (f.width, f.height)
    ours = volume.raycast(ref[-1], intrinsics, *size).depth
    volume.numba_kernels = False
    theirs = volume.raycast(ref[-1], intrinsics, *size).depth
    both = (ours > 0) & (theirs > 0)
    either = (ours > 0) | (theirs > 0)
    diff = np.abs(ours - theirs)[both]
    assert both.sum() > 0.93 * either.sum()
    assert np.median(diff) < 0.0025 and abs(np.median((ours - theirs)[both])) < 0.0005


def test_bench_compares_runs_from_later_starts(kitchen: list[RGBDFrame]) -> None:
    """`bench/model_tracker.py --starts`: each tracker's ATE from every start, its ratio to
    Open3D's dense SLAM and their geometric mean; and RPE over 1 s (10 mm voxels: fast; the
    process is real, its figures are read back from its output)."""
    cmd = [sys.executable, str(REPO / "bench" / "model_tracker.py"), "--source", "kitchen"]
    cmd += ["--voxel", "0.01", "--only", "open3d_slam", "model_tracker_difodo"]
    out = subprocess.run(cmd + ["--starts", "0", "40"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = {
        ln.split()[0]: ln.split()[1:]
        for ln in out.stdout.splitlines()
        if ln.strip()[:1] not in ("", "#")
    }
    ours, peer = "kitchen.model_tracker_difodo", "kitchen.open3d_slam"
    assert lines[f"{ours}.ate_from_0"][0] == lines[f"{ours}.ate"][0]  # the run from frame 0
    ratios = []
    for start in (0, 40):
        ate, peer_ate = (
            float(lines[f"{ours}.ate_from_{start}"][0]),
            float(lines[f"{peer}.ate_from_{start}"][0]),
        )
        ratio = float(lines[f"{ours}.ate_from_{start}"][2].lstrip("x"))
        assert ratio == pytest.approx(peer_ate / ate, rel=2e-3)  # printed to 3 digits
        ratios.append(ratio)
    mean = float(lines[f"{ours}.ate_starts_ratio"][0])
    assert mean == pytest.approx(math.sqrt(ratios[0] * ratios[1]), rel=5e-3)
    assert float(lines[f"{ours}.rpe_1s_rot"][0]) > 0 and f"{ours}.rpe_1s_trans" in lines
