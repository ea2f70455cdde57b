"""Trackers (kiss_icp, rgbd_odometry, ground_truth) on real, recorded and synthetic frames.

- redkitchen-50: 50 real Kinect v1 frames, 640x480, KinectFusion ground truth, about 0.25 m
  and 10 deg of camera motion;
- recordings/scenario-arc: the rendered scenario (512x424, the target spins 32 deg at 2 m),
  cut to the target as the box filter does;
- a ray-cast scene with a known one-axis step: recovered, with the right sign.

ATE / RPE tolerances are about 1.5x what was measured here (see each table).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from kiss_icp.kiss_icp import KissICP as KissIcpPipeline

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.lib import camera, degeneracy, metrics, se3, tum
from rvdslam.nodes.lib.messages import Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.trackers.base import Tracker
from rvdslam.nodes.trackers.difodo import Difodo
from rvdslam.nodes.trackers.ground_truth import GroundTruth
from rvdslam.nodes.trackers.kiss_icp import KissIcp
from rvdslam.nodes.trackers.model_tracker import ModelTracker
from rvdslam.nodes.trackers.rgbd_odometry import RgbdOdometry
from rvdslam.runtime.node import NodeContext

from .conftest import REDKITCHEN, REPO

ARC = REPO / "recordings" / "scenario-arc"


def _index(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    return [ln.split()[1] for ln in lines if ln.strip() and not ln.startswith("#")]


def read_tum(folder: Path, K: tuple[float, float, float, float]) -> list[RGBDFrame]:
    """Frames of a TUM folder, read with OpenCV (colour to RGB), ground truth by line."""
    stamps, gt = tum.read_trajectory(folder / "groundtruth.txt")
    frames = []
    pairs = zip(_index(folder / "depth.txt"), _index(folder / "rgb.txt"), strict=True)
    for i, (d, c) in enumerate(pairs):
        depth = cv2.imread(str(folder / d), cv2.IMREAD_UNCHANGED)
        color = cv2.cvtColor(cv2.imread(str(folder / c)), cv2.COLOR_BGR2RGB)
        fx, fy, cx, cy = K
        frames.append(
            RGBDFrame(
                seq=i, stamp=float(stamps[i]), depth=depth, color=color, depth_scale=1000.0,
                fx=fx, fy=fy, cx=cx, cy=cy, gt_pose=gt[i],
            )
        )  # fmt: skip
    assert frames[0].depth.dtype == np.uint16 and len(frames) == len(gt)
    return frames


@pytest.fixture(scope="module")
def kitchen() -> list[RGBDFrame]:
    """redkitchen-50: 640x480 Kinect v1, fx = fy = 585."""
    if not REDKITCHEN.exists():
        pytest.skip(f"real data not found at {REDKITCHEN}")
    return read_tum(REDKITCHEN, (585.0, 585.0, 320.0, 240.0))


@pytest.fixture(scope="module")
def arc() -> list[RGBDFrame]:
    """recordings/scenario-arc (rendered, 512x424, target spinning 0.53 deg per frame at 2 m),
    cut to the target as the box filter does (rows 100-380, columns 40-450, z <= 2.3 m)."""
    frames = read_tum(ARC, (366.2, 366.2, 259.7, 202.2))
    for f in frames:
        keep = np.zeros(f.depth.shape, bool)
        keep[100:381, 40:451] = True
        f.depth = np.where(keep & (f.depth <= 2300), f.depth, 0).astype(np.uint16)
    return frames


def run_any(tracker: Tracker, frames: list[RGBDFrame]) -> list[Pose]:
    """Poses of any tracker, the model tracker's extra outputs (meshes) ignored."""
    poses = []
    for f in frames:
        out = tracker.process("frames", f)
        poses += [
            msg for port, msg in (out if isinstance(out, list) else out.items()) if port == "poses"
        ]
    return poses


def run(tracker: Tracker, frames: list[RGBDFrame]) -> list[Pose]:
    poses = []
    for f in frames:
        out = tracker.process("frames", f)
        assert isinstance(out["frames"], PosedFrame)
        np.testing.assert_array_equal(out["frames"].pose, out["poses"].T)
        poses.append(out["poses"])
    return poses


def errors(poses: list[Pose], frames: list[RGBDFrame]) -> tuple[float, float, float]:
    """ATE RMSE [m] (SE(3) Umeyama alignment), RPE RMSE over 1 frame [m] and [deg]."""
    est = np.array([p.T for p in poses])
    ref = np.array([f.gt_pose for f in frames])
    rpe = metrics.rpe(ref, est, delta=1)
    return metrics.ate(ref, est).trans_m.rmse, rpe.trans_m.rmse, rpe.rot_deg.rmse


# name -> (tracker, frame stride, ATE [m], RPE [m], RPE [deg]); measured here (2026-12):
# rgbd_odometry PointToPlane frame to frame, all 50 frames: 12.7 mm, 2.5 mm 0.10 deg. The
# others on every second frame (25 frames, twice the motion per step), to keep this file
# fast: kiss_icp 12.7 mm, 5.4 mm 0.19 deg (all 50: 14.8 mm, 3.7 mm 0.15 deg); Hybrid 8.2 mm,
# 6.3 mm 0.33 deg (all 50: 6.8 mm, 4.4 mm 0.23 deg); Intensity 8.1 mm, 7.8 mm 0.36 deg;
# the defaults (PointToPlane to key frames) 9.5 mm, 3.5 mm 0.11 deg. Colour is not
# registered to depth in this data set. Tolerances: about 1.5x.
KITCHEN_CASES = {
    "kiss_icp": (KissIcp, 2, 0.019, 0.008, 0.29),
    "rgbd_p2plane": (partial(RgbdOdometry, reference="frame"), 1, 0.019, 0.004, 0.15),
    "rgbd_hybrid": (
        partial(RgbdOdometry, method="Hybrid", reference="frame"),
        2,
        0.013,
        0.0095,
        0.5,
    ),
    "rgbd_intensity": (
        partial(RgbdOdometry, method="Intensity", reference="frame"),
        2,
        0.013,
        0.012,
        0.55,
    ),
    "rgbd_p2plane_keyframe": (RgbdOdometry, 2, 0.015, 0.0055, 0.17),  # the defaults
}


@pytest.mark.parametrize("case", list(KITCHEN_CASES))
def test_kitchen_ate_rpe(kitchen: list[RGBDFrame], case: str) -> None:
    make, stride, ate_max, rpe_t_max, rpe_r_max = KITCHEN_CASES[case]
    frames = kitchen[::stride]
    tracker = make()
    poses = run(tracker, frames)
    assert all(p.tracking_ok for p in poses)
    np.testing.assert_allclose(poses[0].T, np.eye(4))
    ate, rpe_t, rpe_r = errors(poses, frames)
    print(f"{case}: ATE {ate * 1000:.1f} mm, RPE {rpe_t * 1000:.2f} mm {rpe_r:.3f} deg")
    assert ate < ate_max and rpe_t < rpe_t_max and rpe_r < rpe_r_max
    assert np.all(np.isfinite([p.quality for p in poses]))
    if case.endswith("keyframe"):
        assert 2 <= tracker.summary()["keyframes"] <= len(frames) // 2


# Measured on the 60 frames (2026-12): kiss_icp ATE 9.6 mm, RPE 8.6 mm 0.32 deg;
# rgbd_odometry defaults (PointToPlane to key frames) 2.7 mm, 1.7 mm 0.07 deg, frame to frame
# 9.3 mm, 1.5 mm 0.06 deg. The photometric methods drift (ATE 0.17-0.5 m): not asserted.
ARC_CASES = {
    "kiss_icp": (KissIcp, 0.015, 0.013, 0.5),
    "rgbd_defaults": (RgbdOdometry, 0.0045, 0.0028, 0.1),
    "rgbd_p2plane": (partial(RgbdOdometry, reference="frame"), 0.014, 0.0025, 0.09),
}


@pytest.mark.parametrize("case", list(ARC_CASES))
def test_scenario_arc_ate_rpe(arc: list[RGBDFrame], case: str) -> None:
    make, ate_max, rpe_t_max, rpe_r_max = ARC_CASES[case]
    poses = run(make(), arc)
    assert all(p.tracking_ok for p in poses)
    ate, rpe_t, rpe_r = errors(poses, arc)
    print(f"{case}: ATE {ate * 1000:.1f} mm, RPE {rpe_t * 1000:.2f} mm {rpe_r:.3f} deg")
    assert ate < ate_max and rpe_t < rpe_t_max and rpe_r < rpe_r_max


def test_ground_truth_passes_through(kitchen: list[RGBDFrame]) -> None:
    poses = run(GroundTruth(), kitchen)
    rel = [se3.inv(kitchen[0].gt_pose) @ f.gt_pose for f in kitchen]
    np.testing.assert_allclose([p.T for p in poses], rel, atol=1e-9)
    assert errors(poses, kitchen)[0] < 1e-9
    absolute = run(GroundTruth(relative=False), kitchen)
    np.testing.assert_allclose([p.T for p in absolute], [f.gt_pose for f in kitchen], atol=1e-9)
    assert all(p.tracking_ok for p in absolute)  # a 1 m "jump" from identity is not rejected


def test_ground_truth_without_gt_is_a_clear_error(kitchen: list[RGBDFrame]) -> None:
    tracker = GroundTruth(context=NodeContext(name="tracker"))
    with pytest.raises(ValueError, match=r"'tracker'.*no ground-truth pose.*groundtruth.txt"):
        tracker.process("frames", kitchen[0].replace(gt_pose=None))
    # A gap after ground truth was seen is a lost frame, not an error.
    tracker.process("frames", kitchen[0])
    pose = tracker.process("frames", kitchen[1].replace(gt_pose=None))["poses"]
    assert not pose.tracking_ok


DEPTH_TRACKERS = {
    "kiss_icp": lambda: KissIcp(),
    "rgbd_frame": lambda: RgbdOdometry(method="Hybrid", reference="frame"),
    "rgbd_keyframe": lambda: RgbdOdometry(),  # the defaults: PointToPlane to key frames
}


@pytest.mark.parametrize("name", list(DEPTH_TRACKERS))
def test_zero_depth_is_tracking_lost_then_recovers(kitchen: list[RGBDFrame], name: str) -> None:
    tracker = DEPTH_TRACKERS[name]()
    blank = kitchen[2].replace(depth=np.zeros_like(kitchen[2].depth))
    poses = run(tracker, [kitchen[0], kitchen[1], blank, kitchen[3], kitchen[4]])
    assert [p.tracking_ok for p in poses] == [True, True, False, True, True]
    # Lost: the pose coasts on the motion model (one motion seen: it repeats, per second).
    step = se3.inv(poses[0].T) @ poses[1].T
    dt = (kitchen[2].stamp - kitchen[1].stamp) / (kitchen[1].stamp - kitchen[0].stamp)
    np.testing.assert_allclose(poses[2].T, poses[1].T @ se3.exp(se3.log(step) * dt), atol=1e-9)
    assert tracker.summary()["frames_lost"] == 1
    # After the gap it still tracks (frame 4 relative to frame 0; the camera moved 19 mm,
    # frame-to-frame errors are a few mm per frame here).
    truth = se3.inv(kitchen[0].gt_pose) @ kitchen[4].gt_pose
    assert np.linalg.norm(poses[4].T[:3, 3] - truth[:3, 3]) < 0.03


def test_lost_frame_holds_the_pose_without_coasting(kitchen: list[RGBDFrame]) -> None:
    blank = kitchen[2].replace(depth=np.zeros_like(kitchen[2].depth))
    poses = run(KissIcp(coast_lost=False), [kitchen[0], kitchen[1], blank])
    np.testing.assert_array_equal(poses[2].T, poses[1].T)


def test_lost_frame_after_dropped_frames_coasts_over_the_gap(kitchen: list[RGBDFrame]) -> None:
    """A lost frame 8 periods after the last one (7 dropped before the tracker): the model's
    prediction spans the 8 periods (about 40 mm here) and is gated as a tracked step over 8
    periods is, so the pose coasts over the gap instead of holding (the 8 mm per-period
    limit alone would refuse it)."""
    blank = kitchen[9].replace(depth=np.zeros_like(kitchen[9].depth))
    poses = run(KissIcp(max_jump_m=0.008), [kitchen[0], kitchen[1], blank])
    assert [p.tracking_ok for p in poses] == [True, True, False]
    step = se3.inv(poses[0].T) @ poses[1].T
    dt = (kitchen[9].stamp - kitchen[1].stamp) / (kitchen[1].stamp - kitchen[0].stamp)
    coasted = poses[1].T @ se3.exp(se3.log(step) * dt)
    assert np.linalg.norm(coasted[:3, 3] - poses[1].T[:3, 3]) > 0.008  # beyond one period
    np.testing.assert_allclose(poses[2].T, coasted, atol=1e-9)


@pytest.mark.parametrize("name", list(DEPTH_TRACKERS))
def test_rejected_jump_does_not_become_the_reference(kitchen: list[RGBDFrame], name: str) -> None:
    """A frame stamped as the next but showing 1.3 s later (a 'jump' of 0.17 m, 25 deg in one
    frame period) is lost; the next one tracks as usual."""
    tracker = DEPTH_TRACKERS[name]()
    jump = kitchen[40].replace(stamp=kitchen[2].stamp)  # a gap in time would make it plausible
    poses = run(tracker, [kitchen[0], kitchen[1], jump, kitchen[2], kitchen[3]])
    assert [p.tracking_ok for p in poses] == [True, True, False, True, True]
    fresh = run(DEPTH_TRACKERS[name](), kitchen[:4])
    assert np.linalg.norm(poses[4].T[:3, 3] - fresh[3].T[:3, 3]) < 0.003


@pytest.mark.parametrize("make", [Difodo, ModelTracker], ids=["difodo", "model_tracker"])
def test_dropped_frames_are_not_jumps(arc: list[RGBDFrame], make: type[Tracker]) -> None:
    """A realtime run that dropped 7 of every 8 frames before the tracker: each step spans
    8 frame periods (4.2 deg, 0.12 m of camera motion, beyond the one-period gate of 0.10 m),
    and the gate scales with the time since the previous frame, so the steps are tracked.
    Without the scaling the model tracker lost 6 of 13 frames here (254 mm ATE)."""
    kept = [*arc[:6], *arc[6::8]]
    poses = run_any(make(), kept)
    assert all(p.tracking_ok for p in poses)
    ate, _, _ = errors(poses, kept)
    assert ate < 0.01, ate  # measured: difodo 2.9 mm, model tracker 2.2 mm


@pytest.mark.parametrize("make", [KissIcp, RgbdOdometry], ids=["kiss_icp", "rgbd_odometry"])
def test_lost_for_good_reanchors_on_the_current_frame(kitchen: list[RGBDFrame], make) -> None:
    """Every step above 1 mm is 'implausible', so all but the first frame are lost: every
    `reanchor_after` lost frames in a row the tracker starts again from the current frame."""
    tracker = make(max_jump_m=0.001, reanchor_after=3)
    poses = run(tracker, kitchen[:12])
    ok = [p.tracking_ok for p in poses]
    assert ok == [True] + [False] * 11
    np.testing.assert_array_equal(poses[-1].T, np.eye(4))  # lost frames hold the pose
    summary = tracker.summary()
    restarts = summary["map_restarts"] if "map_restarts" in summary else summary["keyframes"] - 1
    assert restarts == 3  # after frames 3, 6 and 9


@pytest.mark.parametrize("name", list(DEPTH_TRACKERS))
def test_first_frame_blank_then_tracks(kitchen: list[RGBDFrame], name: str) -> None:
    tracker = DEPTH_TRACKERS[name]()
    blank = kitchen[0].replace(depth=np.zeros_like(kitchen[0].depth))
    poses = run(tracker, [blank, kitchen[0], kitchen[2]])
    assert [p.tracking_ok for p in poses] == [False, True, True]
    truth = se3.inv(kitchen[0].gt_pose) @ kitchen[2].gt_pose
    assert np.linalg.norm(poses[2].T[:3, 3] - truth[:3, 3]) < 0.02


@pytest.mark.parametrize("name", [*DEPTH_TRACKERS, "ground_truth"])
def test_reset_restarts_from_identity(kitchen: list[RGBDFrame], name: str) -> None:
    tracker = DEPTH_TRACKERS[name]() if name in DEPTH_TRACKERS else GroundTruth()
    before = run(tracker, kitchen[:4])
    assert np.linalg.norm(before[-1].T[:3, 3]) > 0.005
    tracker.reset()
    assert tracker.summary()["frames_tracked"] == 0
    after = run(tracker, kitchen[6:10])
    np.testing.assert_allclose(after[0].T, np.eye(4), atol=1e-12)
    # Exactly as a fresh tracker (up to the libraries' multi-threaded sums).
    fresh = run(DEPTH_TRACKERS[name]() if name in DEPTH_TRACKERS else GroundTruth(), kitchen[6:10])
    np.testing.assert_allclose([p.T for p in after], [p.T for p in fresh], atol=1e-4)


# --- synthetic scene: a known small motion ---------------------------------------------------
FX, FY, CX, CY, W, H = 300.0, 300.0, 159.5, 119.5, 320, 240


def _scene() -> o3d.t.geometry.RaycastingScene:
    """A back wall and a dozen tilted boxes and spheres 1-2.3 m from the camera (no floor:
    point-to-point ICP slides on a large plane seen at grazing incidence)."""
    scene = o3d.t.geometry.RaycastingScene()
    rng = np.random.default_rng(7)
    meshes = [
        o3d.geometry.TriangleMesh.create_box(6.0, 4.0, 0.05).translate((-3.0, -2.0, 2.4)),
    ]
    for _ in range(12):
        size = rng.uniform(0.1, 0.35, 3)
        centre = (rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.2))
        box = o3d.geometry.TriangleMesh.create_box(*size).translate(-size / 2).translate(centre)
        meshes.append(box.rotate(se3.exp([0, 0, 0, *rng.uniform(-0.8, 0.8, 3)])[:3, :3]))
    for _ in range(4):
        centre = (rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.2))
        meshes.append(o3d.geometry.TriangleMesh.create_sphere(0.12).translate(centre))
    for mesh in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def _render(scene: o3d.t.geometry.RaycastingScene, T_world_cam: np.ndarray, seq: int) -> RGBDFrame:
    """Depth [mm] and a smooth colour pattern fixed to the surfaces, seen from a pose."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u, float)], -1).reshape(-1, 3)
    d_world = d_cam @ T_world_cam[:3, :3].T
    origin = np.broadcast_to(T_world_cam[:3, 3], d_world.shape)
    rays = o3d.core.Tensor(np.hstack([origin, d_world]).astype(np.float32))
    t = scene.cast_rays(rays)["t_hit"].numpy().reshape(H, W)  # = z depth (unit-z rays)
    t[~np.isfinite(t)] = 0
    p = (origin + d_world * t.reshape(-1, 1)).reshape(H, W, 3)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    grey = 0.5 + 0.15 * (
        np.sin(31 * x + 17 * z) + np.cos(29 * y - 13 * z) + np.sin(23 * z + 19 * x)
    )
    color = np.repeat((np.clip(grey, 0, 1) * 255).astype(np.uint8)[..., None], 3, axis=2)
    depth = np.round(t * 1000).astype(np.uint16)
    return RGBDFrame(
        seq=seq, stamp=seq / 30, depth=depth, color=color, fx=FX, fy=FY, cx=CX, cy=CY,
        gt_pose=T_world_cam,
    )  # fmt: skip


@pytest.fixture(scope="module")
def scene() -> o3d.t.geometry.RaycastingScene:
    return _scene()


SYNTHETIC_MOTIONS = {
    "translate_x": se3.make(t=[0.012, 0, 0]),
    "translate_y": se3.make(t=[0, -0.010, 0]),
    "translate_z": se3.make(t=[0, 0, 0.015]),
    "rotate_x": se3.exp([0, 0, 0, np.radians(1.0), 0, 0]),
    "rotate_y": se3.exp([0, 0, 0, 0, np.radians(-1.0), 0]),
    "rotate_z": se3.exp([0, 0, 0, 0, 0, np.radians(1.5)]),
}
# name -> (tracker, pose error [m], [deg], error on the moving axis relative to the step).
# Measured: PointToPlane <= 0.6 mm 0.05 deg; Hybrid <= 5.4 mm 0.13 deg, Intensity <= 11 mm
# 0.41 deg (photometric terms on an aliased rendered texture); KISS-ICP at 1 cm voxels, every
# pixel (point-to-point against one voxelised frame, y shift and x tilt trade off) <= 5.3 mm
# 0.30 deg, up to 52 % off on the moving axis (twice that at its 2 cm default).
SYNTHETIC_TRACKERS = {
    "kiss_icp": (lambda: KissIcp(voxel_size=0.01, stride=1), 0.008, 0.5, 0.8),
    "rgbd_p2plane": (lambda: RgbdOdometry(method="PointToPlane"), 0.001, 0.08, 0.1),
    "rgbd_hybrid": (lambda: RgbdOdometry(method="Hybrid"), 0.008, 0.2, 0.5),
    "rgbd_intensity": (lambda: RgbdOdometry(method="Intensity"), 0.015, 0.6, 0.5),
    "ground_truth": (lambda: GroundTruth(), 1e-9, 1e-6, 1e-6),
}


@pytest.mark.parametrize("motion", list(SYNTHETIC_MOTIONS))
@pytest.mark.parametrize("name", list(SYNTHETIC_TRACKERS))
def test_synthetic_motion_recovered(scene, name: str, motion: str) -> None:
    """The camera moves by a known step (1-1.5 cm or 1-1.5 deg along one axis)."""
    make, tol_m, tol_deg, tol_axis = SYNTHETIC_TRACKERS[name]
    T = SYNTHETIC_MOTIONS[motion]
    frames = [_render(scene, np.eye(4), 0), _render(scene, T, 1)]
    poses = run(make(), frames)
    assert poses[1].tracking_ok
    err = se3.inv(T) @ poses[1].T
    print(f"{name} {motion}: {np.linalg.norm(err[:3, 3]) * 1000:.2f} mm "
          f"{np.degrees(se3.rotation_angle(err)):.3f} deg")  # fmt: skip
    assert np.linalg.norm(err[:3, 3]) < tol_m
    assert np.degrees(se3.rotation_angle(err)) < tol_deg
    # Right sign and size on the axis that moved (a sign error would be 200 % off).
    moved, truth = se3.log(poses[1].T), se3.log(T)
    axis = int(np.argmax(np.abs(truth)))
    assert np.sign(moved[axis]) == np.sign(truth[axis])
    assert abs(moved[axis] - truth[axis]) < tol_axis * abs(truth[axis])


def test_kiss_icp_is_upstream_register_frame(kitchen: list[RGBDFrame]) -> None:
    """`KissIcp` splits upstream `KissICP.register_frame` in two (the map takes only accepted
    poses) through its internals: while every frame is accepted, the poses must be upstream's,
    so an upgrade of kiss-icp that changes the pipeline fails here, not silently."""
    frames = kitchen[:20:2]
    ours = KissIcp(max_num_threads=1)
    poses = run(ours, frames)
    assert all(p.tracking_ok for p in poses)
    upstream = KissIcpPipeline(ours.config)
    p = ours.params
    for frame, pose in zip(frames, poses, strict=True):
        points = camera.backproject(
            frame.depth_m(), frame.fx, frame.fy, frame.cx, frame.cy, p.stride
        )
        upstream.register_frame(points, np.zeros(len(points)))
        np.testing.assert_allclose(pose.T, upstream.last_pose, atol=1e-9)


REPEATABLE = {
    "kiss_icp": KissIcp,
    "rgbd_odometry": RgbdOdometry,
    "difodo": Difodo,
    "model_tracker_icp": partial(ModelTracker, method="icp"),
    "model_tracker_difodo": ModelTracker,
}


@pytest.mark.parametrize("name", list(REPEATABLE))
def test_identical_runs_give_identical_trajectories(arc: list[RGBDFrame], name: str) -> None:
    """The same frames and params give the same poses, bit for bit (issue 12: model_tracker
    icp ended 0.245 m and 1.345 m ATE on two identical runs; Open3D's threaded sums)."""
    first, second = (run_any(REPEATABLE[name](), arc[:16]) for _ in range(2))
    np.testing.assert_array_equal([p.T for p in first], [p.T for p in second])


# --- a degenerate view: the upper stage end-on -------------------------------------------
@pytest.fixture(scope="module")
def stage_end_on() -> list[RGBDFrame]:
    """60 frames (4 s) of the upper stage's flat spin at 6 deg/s, no lab, around its
    end-on view (spin 248-272 deg): a disc whose roll depth cannot see."""
    scenario = Scenario(target="upper_stage", background=False, spin_rate_dps=6.0)
    return [scenario.frame(i) for i in range(620, 680)]


def test_end_on_disc_is_degenerate_in_roll(stage_end_on: list[RGBDFrame]) -> None:
    """The view's information leaves roll about the stage axis (the optical axis, end-on)
    unconstrained (weakest/strongest 1.3e-3 at 264 deg), while the GEO mock-up's view at
    the same spin angle constrains every direction (weakest 0.03 and more)."""
    frame = stage_end_on[40]  # spin 264 deg
    geo = Scenario(target="geo", background=False, spin_rate_dps=6.0).frame(660)
    for f, degenerate in ((frame, True), (geo, False)):
        z = f.depth_m()
        info = degeneracy.surface_information(z, f.K, 4)
        c = degeneracy.analyse(info, *degeneracy.view_extent(z, f.K, 4), 3e-3)
        assert c.degenerate is degenerate, c.values / c.values[-1]
    c = degeneracy.analyse(
        degeneracy.surface_information(frame.depth_m(), frame.K, 4),
        *degeneracy.view_extent(frame.depth_m(), frame.K, 4),
        3e-3,
    )
    assert c.weakest() == "rz" and np.count_nonzero(~c.constrained) == 1


def test_smoothed_normals_separate_a_sphere_from_a_well_constrained_body() -> None:
    """Raw-depth normals carry the sensor's noise into every direction: the sphere's three
    unobservable rotations read 2.2e-3 of the strongest with them, at the 3e-3 threshold;
    with depth smoothed 5 x 5 they read about 1e-4 (noise-free raw: 1.5e-4), while geo stays
    above 0.02 (measured on these frames, lab off)."""
    ratios = {}
    for target in ("sphere", "geo"):
        f = Scenario(target=target, background=False, spin_rate_dps=10.0).frame(100)
        z = f.depth_m()
        c = degeneracy.analyse(
            degeneracy.surface_information(z, f.K, 4), *degeneracy.view_extent(z, f.K, 4), 3e-3
        )
        ratios[target] = c.values / c.values[-1]
    print(ratios)
    assert np.all(ratios["sphere"][:3] < 1e-3) and ratios["sphere"][3] > 3e-3
    assert ratios["geo"][0] > 1e-2


def test_a_bare_sphere_observes_no_rotation_where_a_flat_face_does() -> None:
    """Both leave three directions free, but only the sphere's span every rotation: the
    motion prior's test of a key frame that observes no rotation (`observes_rotation`)."""
    f = Scenario(target="sphere", background=False, spin_rate_dps=10.0).frame(100)
    z = f.depth_m()
    sphere = degeneracy.analyse(
        degeneracy.surface_information(z, f.K, 4), *degeneracy.view_extent(z, f.K, 4), 1.5e-2
    )
    wall = np.where(z > 0, 2.0, 0.0)  # a flat face seen head-on, where the sphere is
    face = degeneracy.analyse(
        degeneracy.surface_information(wall, f.K, 4), *degeneracy.view_extent(wall, f.K, 4), 1.5e-2
    )
    assert np.count_nonzero(~sphere.constrained) == 3 and not sphere.observes_rotation(0.5)
    assert np.count_nonzero(~face.constrained) == 3 and face.observes_rotation(0.5)


def test_motion_model_carries_the_pose_through_the_degenerate_view(
    stage_end_on: list[RGBDFrame],
) -> None:
    """rgbd_odometry through the end-on span: with the constant-spin model in the
    unconstrained direction the end drift over these 24 deg was 189 mm / 9.9 deg, without it
    (ratio 0) 373 mm / 18.6 deg (measured; both coast through their 6-9 lost frames); most
    frames are reported degenerate, none without. (kiss_icp, which fails on this body from
    its first frames at 10 deg/s, gains nothing here: 185 mm / 7.6 deg against 192 / 8.0.)"""
    ref = np.array([se3.inv(stage_end_on[0].gt_pose) @ f.gt_pose for f in stage_end_on])
    drift = {}
    for ratio in (3e-3, 0.0):
        tracker = RgbdOdometry(degenerate_ratio=ratio)
        poses = run(tracker, stage_end_on)
        flagged = sum(p.degenerate for p in poses)
        assert tracker.summary()["frames_degenerate"] == flagged
        assert (flagged >= 40) if ratio else (flagged == 0)
        drift[ratio] = metrics.end_drift(ref, np.array([p.T for p in poses]))
    print({r: (d.trans_m, d.rot_deg) for r, d in drift.items()})
    assert drift[3e-3].rot_deg < 13.0 and drift[3e-3].rot_deg < 0.65 * drift[0.0].rot_deg
    assert drift[3e-3].trans_m < 0.25 and drift[3e-3].trans_m < 0.65 * drift[0.0].trans_m
