"""DIFODO: known motions on synthetic depth, ATE on real Kinect frames, degenerate input,
kernels under bounds checking, determinism."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import open3d as o3d
import pytest

from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.lib import se3, tum
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.difodo import (
    Difodo,
    DifodoParams,
    _right_increment,
    _Solution,
    settings_for,
)
from rvdslam.nodes.trackers.difodo_kernels import pyramid_down, subsample_depth, warp_depth
from tests.conftest import REDKITCHEN, REPO, rvdslam, write_graph

DATA = REDKITCHEN

# A deliberately non-square, off-centre camera: the tracker must use the real intrinsics.
W, H = 320, 240
K = {"fx": 310.0, "fy": 300.0, "cx": 158.3, "cy": 117.6}
START = se3.exp(np.array([0.05, -0.03, 0.02, 0.02, -0.03, 0.01]))  # T_map_prev, not identity


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float):
    m = o3d.geometry.TriangleMesh.create_box(x1 - x0, y1 - y0, z1 - z0)
    m.translate((x0, y0, z0))
    return o3d.t.geometry.TriangleMesh.from_legacy(m)


def _scene(planar: bool = False) -> o3d.t.geometry.RaycastingScene:
    """A room corner with three boxes (every motion observable), or a single wall."""
    scene = o3d.t.geometry.RaycastingScene()
    boxes = (
        [_box(-5, 5, -5, 5, 2.0, 2.1)]
        if planar
        else [
            _box(-3, 3, -3, 3, 2.6, 2.7),  # back wall
            _box(-3, 3, 0.5, 0.6, -1, 3),  # floor (optical y points down)
            _box(-1.1, -1.0, -3, 3, -1, 3),  # left wall
            _box(0.1, 0.5, 0.0, 0.5, 1.5, 1.9),
            _box(-0.6, -0.3, -0.5, 0.5, 1.9, 2.2),
            _box(0.4, 0.8, -0.6, -0.2, 2.0, 2.3),
        ]
    )
    for b in boxes:
        scene.add_triangles(b)
    return scene


def _render(scene: o3d.t.geometry.RaycastingScene, T_map_cam: np.ndarray, seq: int) -> RGBDFrame:
    """Exact depth (0.2 mm steps) of the camera at T_map_cam: rays through (u - cx) / fx."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack(
        [(u - K["cx"]) / K["fx"], (v - K["cy"]) / K["fy"], np.ones((H, W))], axis=-1
    ).reshape(-1, 3)
    dirs = d @ T_map_cam[:3, :3].T  # unit z in the camera: t_hit is the depth
    origins = np.broadcast_to(T_map_cam[:3, 3], dirs.shape)
    rays = o3d.core.Tensor(np.hstack([origins, dirs]).astype(np.float32))
    t = scene.cast_rays(rays)["t_hit"].numpy().reshape(H, W)
    depth = np.round(np.where(np.isfinite(t), t, 0.0) * 5000.0).astype(np.uint16)
    return RGBDFrame(seq=seq, stamp=seq / 30.0, depth=depth, depth_scale=5000.0, **K)


@pytest.fixture(scope="module")
def room() -> o3d.t.geometry.RaycastingScene:
    return _scene()


def _track(frames: list[RGBDFrame], **params) -> tuple[Difodo, list]:
    tracker = Difodo(**params)
    return tracker, [tracker.process("frames", f)["poses"] for f in frames]


AXES = ["x", "y", "z", "rx", "ry", "rz"]
STEP_M, STEP_RAD = 0.01, np.radians(0.5)
TOL_M, TOL_DEG = 0.001, 0.03  # measured: <= 0.34 mm and <= 0.008 deg per component


@pytest.mark.parametrize("axis", range(6), ids=AXES)
def test_recovers_known_motion_per_axis(room, axis: int) -> None:
    xi = np.zeros(6)
    xi[axis] = STEP_M if axis < 3 else STEP_RAD
    motion = se3.exp(xi)  # T_prev_curr
    frames = [_render(room, START, 0), _render(room, START @ motion, 1)]
    _, poses = _track(frames)
    assert poses[0].tracking_ok and np.allclose(poses[0].T, np.eye(4))
    assert poses[1].tracking_ok
    # T_map_curr = T_map_prev @ T_prev_curr, with the map at the first camera.
    est = poses[1].T
    np.testing.assert_allclose(est[:3, 3], motion[:3, 3], atol=TOL_M)
    err_rot = se3.log(se3.inv(motion) @ est)[3:]
    np.testing.assert_allclose(np.degrees(err_rot), 0.0, atol=TOL_DEG)
    cov = poses[1].covariance
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert 0.0 < poses[1].quality < 0.005  # weighted RMS range-flow residual [m]


def test_sequence_composes_and_downsample_keeps_intrinsics(room) -> None:
    step = se3.exp(np.array([0.006, -0.003, 0.008, np.radians(0.2), np.radians(-0.3), 0.0]))
    truth = [START @ np.linalg.matrix_power(step, k) for k in range(5)]
    frames = [_render(room, T, k) for k, T in enumerate(truth)]
    _, poses = _track(frames, downsample=2, ctf_levels=3)
    assert all(p.tracking_ok for p in poses)
    expected = se3.inv(truth[0]) @ truth[-1]
    assert np.linalg.norm(poses[-1].T[:3, 3] - expected[:3, 3]) < 0.004
    assert np.degrees(se3.rotation_angle(se3.inv(expected) @ poses[-1].T)) < 0.25


def test_degenerate_input_loses_tracking_without_raising(room) -> None:
    zero = RGBDFrame(seq=0, depth=np.zeros((H, W), np.uint16), **K)
    tracker, poses = _track([zero, zero.replace(seq=1)])
    assert not poses[0].tracking_ok and not poses[1].tracking_ok
    assert np.allclose(poses[1].T, np.eye(4))
    wall = _scene(planar=True)  # a plane leaves 3 of 6 motions unobservable
    _, poses = _track(
        [_render(wall, np.eye(4), 0), _render(wall, se3.exp([0.01, 0, 0, 0, 0, 0]), 1)]
    )
    assert not poses[1].tracking_ok
    # After the loss it recovers, and reset restarts from identity.
    tracker.process("frames", _render(room, START, 2))
    out = tracker.process("frames", _render(room, START @ se3.exp([0, 0, 0.01, 0, 0, 0]), 3))
    assert out["poses"].tracking_ok
    # A lost frame in between: the next motion (2 cm, 0.3 deg) is measured from the last
    # tracked frame (measured error 1.3 mm).
    step = se3.exp([0.004, 0.0, 0.012, 0.0, np.radians(0.3), 0.0])
    tracker.process("frames", zero.replace(seq=4))
    out = tracker.process("frames", _render(room, START @ se3.exp([0, 0, 0.01, 0, 0, 0]) @ step, 5))
    assert out["poses"].tracking_ok
    np.testing.assert_allclose(
        out["poses"].T[:3, 3], (se3.exp([0, 0, 0.01, 0, 0, 0]) @ step)[:3, 3], atol=0.0025
    )
    tracker.reset()
    assert np.allclose(tracker.T_map_camera, np.eye(4)) and tracker.frames_seen == 0


def test_information_is_the_evidence_behind_the_covariance(room) -> None:
    """Motion.information is J^T W J of the finest level: symmetric, positive definite in a
    room (all six motions observable), and the covariance is its inverse times the
    residual variance."""
    tracker = Difodo()
    frames = [_render(room, START, 0), _render(room, START @ se3.exp([0.01, 0, 0, 0, 0.01, 0]), 1)]
    tracker.process("frames", frames[0])
    motion = tracker.estimate(frames[1])
    info = motion.information
    assert info.shape == (6, 6) and np.allclose(info, info.T)
    assert np.all(np.linalg.eigvalsh(info) > 0)
    product = motion.covariance @ info
    np.testing.assert_allclose(product, product[0, 0] * np.eye(6), atol=1e-6 * product[0, 0])


def test_information_is_of_the_right_increment() -> None:
    """Motion's convention is delta in T @ exp(delta); the solve's increment is exp(d) @ T.
    The quadratic forms must agree for every small delta."""
    T = se3.exp(np.array([0.03, -0.02, 0.05, 0.1, -0.2, 0.15]))
    left_info = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    right = _right_increment(_Solution(T, 0.0, np.linalg.inv(left_info), left_info))
    rng = np.random.default_rng(3)
    for delta in rng.normal(scale=1e-6, size=(5, 6)):
        d_left = se3.log(T @ se3.exp(delta) @ se3.inv(T))  # exp(d_left) @ T = T @ exp(delta)
        assert np.isclose(delta @ right.information @ delta, d_left @ left_info @ d_left)
    np.testing.assert_allclose(right.covariance @ right.information, np.eye(6), atol=1e-9)


def test_auto_settings_go_by_image_width() -> None:
    """'auto' takes AUTO_SETTINGS' row for the width (the study behind it is noted there);
    explicit values win."""
    assert settings_for(DifodoParams(), 640) == (2, 5)
    assert settings_for(DifodoParams(), 512) == (1, 3)
    assert settings_for(DifodoParams(downsample=1, ctf_levels=4), 640) == (1, 4)
    with pytest.raises(ValueError, match="ctf_levels"):
        DifodoParams(ctf_levels=9)


def test_pyramid_kernels() -> None:
    depth = np.full((48, 64), 2000, np.uint16)
    depth[:, 40:] = 2600  # a step of 0.6 m: never averaged across
    depth[10, 10] = 0  # a hole takes its nearest valid neighbour
    z = subsample_depth(depth, 1e-3, 2, 2.5)
    assert z.shape == (24, 32) and np.all(z[:, 20:] == 0)  # beyond max_depth
    coarse = pyramid_down(
        subsample_depth(depth, 1e-3, 1, 5.0), np.full((5, 5), 1 / 25, np.float32), 0.1
    )
    assert coarse.shape == (24, 32)
    np.testing.assert_allclose(coarse[:, :19], 2.0, atol=1e-6)
    np.testing.assert_allclose(coarse[:, 21:], 2.6, atol=1e-6)


def _ate(est: np.ndarray, gt: np.ndarray) -> float:
    """RMS position error after the best rigid alignment (Umeyama, no scale)."""
    mu_e, mu_g = est.mean(0), gt.mean(0)
    U, _, Vt = np.linalg.svd((gt - mu_g).T @ (est - mu_e))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return float(np.sqrt(np.mean(np.sum((gt - (est - mu_e) @ R.T - mu_g) ** 2, axis=1))))


@pytest.mark.skipif(not DATA.is_dir(), reason="redkitchen-50 not available")
def test_redkitchen_ate() -> None:
    frames = [e["frames"] for e in TumReader(path=str(DATA), color=False).generate()]
    tracker, poses = _track(frames)  # auto at 640x480: downsample 2, 5 levels
    assert tracker.frames_lost == 0
    gt_t, gt = tum.read_trajectory(DATA / "groundtruth.txt")
    gt = gt[[int(np.argmin(np.abs(gt_t - f.stamp))) for f in frames]]
    est = np.array([p.T for p in poses])
    # measured 13.0 mm (downsample 1 / 4 levels: 12.4 mm; MRPT's CDifodo there: 14.3 mm)
    assert _ate(est[:, :3, 3], gt[:, :3, 3]) < 0.015
    # per-frame drift: measured 2.58 mm and 0.098 deg RMS (MRPT at 1 / 4: 2.78 mm, 0.105 deg)
    rel = [se3.inv(se3.inv(gt[k]) @ gt[k + 1]) @ se3.inv(est[k]) @ est[k + 1] for k in range(49)]
    assert np.sqrt(np.mean([np.sum(r[:3, 3] ** 2) for r in rel])) < 0.0032
    assert np.degrees(np.sqrt(np.mean([se3.rotation_angle(r) ** 2 for r in rel]))) < 0.12


def exercise_kernels(data: str) -> None:
    """Every kernel on the cases that went out of bounds; run under NUMBA_BOUNDSCHECK=1.

    Points warped to just left of the last column (rounded onto it in float32: the
    segfault) and half a pixel left of the image; odd image sizes and pyramids whose
    coarsest levels are a few pixels or empty; real 640x480 frames where the unchecked
    kernels wrote out of bounds (frames 4-10 of redkitchen-50, measured: frame 6).
    """
    rows, cols = 37, 53
    depth = np.full((rows, cols), 2.0, np.float32)
    k = np.array([50.0, 50.0, 26.1, 18.3])
    for shift in (1e-9, 0.5, -0.5):  # old cx, cy = new - shift: points move left and up
        out = warp_depth(depth, np.eye(4), k, k - [0.0, 0.0, shift, shift], 4.0)
        np.testing.assert_allclose(out[1:-1, 1:-1], 2.0, rtol=1e-6, err_msg=str(shift))
    rng = np.random.default_rng(7)
    field = rng.normal(size=(9, 11)).cumsum(0).cumsum(1)
    z = 2.0 + 0.1 * np.kron(field, np.ones((12, 12)))  # 108x132, steps every 12 px
    for params in ({"ctf_levels": 5}, {"downsample": 3, "ctf_levels": 8}):
        tracker = Difodo(**params)
        for s in range(4):
            d = np.round(z[s : s + 61, 2 * s : 2 * s + 83] * 5000).astype(np.uint16)
            tracker.process("frames", RGBDFrame(seq=s, depth=d, depth_scale=5000.0, **K))
    if os.path.isdir(data):
        frames = [
            e["frames"] for e in TumReader(path=data, color=False, start=4, stop=11).generate()
        ]
        for params in ({}, {"downsample": 2, "occlusion_slope": 0.0}):
            _track(frames + frames[::-1], **params)
    print("kernels exercised")


def test_kernels_stay_in_bounds_and_compile_once(tmp_path) -> None:
    """Bounds-checked compilation in its own cache dir (the normal cache stays unchecked);
    the first process says it compiles, a second one loads the kernels from that cache."""
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path)}
    logs = "import logging; logging.basicConfig(level=logging.INFO); "
    first = f"from tests.test_difodo import exercise_kernels; exercise_kernels({str(DATA)!r})"
    second = "from tests.test_difodo import exercise_kernels; exercise_kernels('')"
    runs = [
        subprocess.run(
            [sys.executable, "-c", logs + code],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        for code in (first, second)
    ]
    for run in runs:
        assert run.returncode == 0, run.stderr[-3000:]
        assert "kernels exercised" in run.stdout
    assert "compiling kernels (first run only)" in runs[0].stderr
    assert "compiling" not in runs[1].stderr


DETERMINISM_GRAPH = """
name: difodo-determinism
nodes:
  camera: {{type: tum_reader, params: {{path: '{data}', color: false, stop: 15}}}}
  tracker: {{type: difodo, inputs: {{frames: camera/frames}}}}
  traj: {{type: trajectory_writer, inputs: {{poses: tracker/poses}}}}
"""


def test_same_frames_same_trajectory(tmp_path, redkitchen) -> None:
    """Two runs in separate processes, the first compiling the kernels into an empty cache
    and the second loading them from it: the same trajectory file, byte for byte (1e-9 m).
    With fastmath's reassociation the compiled and the cached kernels gave different
    trajectories (the model tracker on redkitchen-50: ATE 5.518497 against 5.513456 mm)."""
    graph = write_graph(tmp_path, DETERMINISM_GRAPH.format(data=redkitchen))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "kernels")}
    texts = []
    for run in ("a", "b"):
        done = rvdslam("run", str(graph), "--out", str(tmp_path / run), env=env)
        assert done.returncode == 0, done.stderr[-2000:]
        texts.append((tmp_path / run / "trajectory.txt").read_text())
    assert texts[0] == texts[1] and len(texts[0].splitlines()) >= 15
    # (in one process, bit for bit: tests/test_trackers.py, every tracker)
