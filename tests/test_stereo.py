"""stereo_depth on an exactly rendered stereo pair of a known scene: a textured plane about 2 m
away, seen by a ZED-like pair (12 cm baseline, 672x376) with lens distortion and a slightly
rotated right camera, so rectification matters. Depth error against the true depth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvdslam.nodes.filters.stereo_depth import StereoDepth
from rvdslam.nodes.lib.messages import StereoPair

W, H = 672, 376
K = np.array([[350.0, 0, 336.0], [0, 350.0, 188.0], [0, 0, 1]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
R = Rotation.from_euler("xyz", [0.3, -0.5, 0.2], degrees=True).as_matrix()
T = np.array([-0.12, 0.001, 0.0])  # x_right = R x_left + T: right camera 12 cm to the right
NORMAL = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])
POINT = np.array([0.0, 0.0, 2.0])  # the plane passes through 2 m on the left optical axis
TEX_M_PER_PX = 0.001


def texture() -> np.ndarray:
    rng = np.random.default_rng(1)
    noise = rng.uniform(0, 255, (3000, 3000)).astype(np.float32)
    return cv2.GaussianBlur(noise, (0, 0), 3.0) * 4 - 384  # band-limited, full contrast


def view(tex: np.ndarray, Rc: np.ndarray, Tc: np.ndarray) -> np.ndarray:
    """The plane seen by a camera with x_cam = Rc x_left + Tc (the true lens, exact rays)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, DIST).reshape(-1, 2)
    d = np.hstack([rays, np.ones((len(rays), 1))]) @ Rc  # directions in the left frame
    o = -Rc.T @ Tc
    s = (NORMAL @ POINT - NORMAL @ o) / (d @ NORMAL)
    X = o + s[:, None] * d - POINT
    e1 = np.cross(NORMAL, [0, 1, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(NORMAL, e1)
    mx = (X @ e1 / TEX_M_PER_PX + tex.shape[1] / 2).astype(np.float32).reshape(H, W)
    my = (X @ e2 / TEX_M_PER_PX + tex.shape[0] / 2).astype(np.float32).reshape(H, W)
    return np.clip(cv2.remap(tex, mx, my, cv2.INTER_LINEAR), 0, 255).astype(np.uint8)


def true_rectified_depth() -> np.ndarray:
    R1, _, P1, _, _, _, _ = cv2.stereoRectify(
        K, DIST, K, DIST, (W, H), R, T.reshape(3, 1), alpha=0, flags=cv2.CALIB_ZERO_DISPARITY
    )
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    r = np.stack([(u - P1[0, 2]) / P1[0, 0], (v - P1[1, 2]) / P1[1, 1], np.ones_like(u)], -1)
    return (NORMAL @ POINT) / (r @ R1 @ NORMAL)  # depth along the rectified axis


@pytest.fixture(scope="module")
def pair() -> StereoPair:
    tex = texture()
    left, right = view(tex, np.eye(3), np.zeros(3)), view(tex, R, T)
    rgb = [np.repeat(i[..., None], 3, axis=2) for i in (left, right)]
    return StereoPair(
        seq=4,
        stamp=0.5,
        left=rgb[0],
        right=rgb[1],
        K_left=K,
        K_right=K,
        R=R,
        T=T,
        dist_left=DIST,
        dist_right=DIST,
        gt_pose=np.eye(4),
    )


def test_depth_at_two_metres_against_the_truth(pair):
    node = StereoDepth(num_disparities=48, block_size=5)
    f = node.process("pairs", pair)["frames"]
    assert f.depth.shape == (H, W) and f.color.shape == (H, W, 3) and f.seq == 4
    assert f.distortion is None and f.gt_pose is not None
    est = f.depth_m()
    truth = true_rectified_depth()
    assert 1.6 < truth[H // 2, W // 2] < 2.4
    valid = est > 0
    err = np.abs(est[valid] - truth[valid])
    median, p95 = float(np.median(err)), float(np.percentile(err, 95))
    print(
        f"stereo depth at ~2 m: median {median * 1000:.1f} mm, p95 {p95 * 1000:.1f} mm, "
        f"valid {valid.mean():.1%}"
    )
    # one disparity pixel is z^2/(f B) = 95 mm here. Measured: median 16 mm (0.17 px of
    # disparity), p95 120 mm, 92.8 % valid - the bounds leave room for OpenCV versions
    assert valid.mean() > 0.85
    assert median < 0.025 and p95 < 0.2


def test_rectification_is_cached_until_the_calibration_changes(pair):
    node = StereoDepth()
    node.process("pairs", pair)
    maps = node.rect["maps"]
    node.process("pairs", pair)
    assert node.rect["maps"] is maps
    moved = pair.replace(T=np.array([-0.06, 0.0, 0.0]))
    f = node.process("pairs", moved)["frames"]
    assert node.rect["maps"] is not maps and f.fx > 0


def test_even_block_size_is_refused():
    with pytest.raises(ValueError, match="odd"):
        StereoDepth(block_size=4)


def test_the_scenario_stereo_mode_against_its_own_true_depth():
    from rvdslam.nodes.drivers.scenario import Scenario

    scenario = Scenario(frames=1, stereo_baseline_m=0.12, noise=False)
    out = next(iter(scenario.generate()))
    truth, pair = out["frames"], out["stereo"]
    np.testing.assert_allclose(pair.T, [-0.12, 0, 0])
    assert pair.right.shape == pair.left.shape and not np.array_equal(pair.left, pair.right)
    f = StereoDepth(num_disparities=64, block_size=5).process("pairs", pair)["frames"]
    # no distortion, no rotation: the rectified camera is the scenario's, pixel for pixel
    assert (f.fx, f.cx, f.cy) == pytest.approx((truth.fx, truth.cx, truth.cy), abs=0.01)
    est, gt = f.depth_m(), truth.depth_m()
    near = (est > 0) & (np.abs(gt - 2.0) < 0.4)  # the target, about 2 m away
    err = np.abs(est[near] - gt[near])
    # measured: median 29 mm, p95 106 mm (MLI and solar cells carry little texture)
    assert near.sum() > 5000 and np.median(err) < 0.05 and np.percentile(err, 95) < 0.2
