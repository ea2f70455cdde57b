"""Calibration on rendered board views with known intrinsics and distortion.

Each view is rendered exactly: every pixel (4 sub-samples) is undistorted to its ray with the
true lens, intersected with the board plane and coloured from the board - so the images carry
the lens's distortion the way a real camera's do.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvdslam.nodes.commands import calibrate as calibrate_command
from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.calibration import Board, calibrate, detect
from tests.conftest import rvdslam

W, H = 640, 480
K = np.array([[525.0, 0.0, 322.3], [0.0, 523.0, 241.7], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
CHECKER = Board("checkerboard", 9, 6, 0.03)
CHARUCO = Board("charuco", 7, 5, 0.04, 0.03)


@cache
def pixel_rays() -> np.ndarray:
    """Normalised rays (H*W, 3) of the pixel centres through the true lens (computed once)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    px = np.stack([u, v], -1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(px, K, DIST, criteria=crit).reshape(-1, 2)
    return np.hstack([xy, np.ones((len(xy), 1))])


def board_points(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Board-plane coordinates (H, W, 2) [m] seen by each pixel centre."""
    d = pixel_rays() @ R  # rays in board axes: R^T d
    o = -R.T @ t  # camera centre in board axes
    s = -o[2] / d[:, 2]
    return (o[:2] + s[:, None] * d[:, :2]).reshape(H, W, 2)


def _edge_ramp(x: np.ndarray, footprint: np.ndarray, sq: float) -> np.ndarray:
    """A square wave of period 2*sq in x, box-filtered over the pixel's footprint (-1..1)."""
    q = x / sq
    frac = q - np.floor(q)
    sign = np.where(np.floor(q) % 2 == 0, 1.0, -1.0)
    return sign * np.clip(np.minimum(frac, 1 - frac) * sq / (0.5 * footprint), 0.0, 1.0)


def render_checker_view(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A checkerboard view, anti-aliased analytically: each edge is a ramp as wide as the
    pixel's footprint on the board (a box filter), so corners carry no sampling bias."""
    p = board_points(R, t)
    sq = CHECKER.square_m
    gu, gv = np.gradient(p, axis=1), np.gradient(p, axis=0)
    wx, wy = np.abs(gu[..., 0]) + np.abs(gv[..., 0]), np.abs(gu[..., 1]) + np.abs(gv[..., 1])
    pattern = 127.5 - 107.5 * _edge_ramp(p[..., 0], wx, sq) * _edge_ramp(p[..., 1], wy, sq)
    i, j = np.floor(p[..., 0] / sq), np.floor(p[..., 1] / sq)
    inside = (i >= -1) & (i < CHECKER.cols) & (j >= -1) & (j < CHECKER.rows)
    margin = (i >= -2) & (i < CHECKER.cols + 1) & (j >= -2) & (j < CHECKER.rows + 1)
    return np.rint(np.where(inside, pattern, np.where(margin, 235.0, 110.0))).astype(np.uint8)


def render_charuco_view(R: np.ndarray, t: np.ndarray, image: np.ndarray, ppm: float):
    """A ChArUco view sampled from the board image, pre-blurred to about the output pixel size."""
    p = board_points(R, t).astype(np.float32) * ppm
    soft = cv2.GaussianBlur(image, (0, 0), 1.0)
    return cv2.remap(soft, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderValue=235)


def poses(centre: np.ndarray, n: int, seed: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    """Views spread over the image and tilted up to ~35 degrees, the board fully in view."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        angles = rng.uniform(-35, 35, 2)
        R = Rotation.from_euler("xyz", [angles[0], angles[1], rng.uniform(-15, 15)], degrees=True)
        R = R.as_matrix()
        target = np.array([0.06 * np.cos(2.4 * k), 0.045 * np.sin(2.4 * k), 0.55 + 0.05 * (k % 3)])
        out.append((R, target - R @ centre))
    return out


def render_checker(n: int) -> list[np.ndarray]:
    centre = np.array([(CHECKER.cols - 1) / 2, (CHECKER.rows - 1) / 2, 0]) * CHECKER.square_m
    return [render_checker_view(R, t) for R, t in poses(centre, n)]


def write_recording(root, images) -> None:
    (root / "rgb").mkdir(parents=True)
    lines = []
    for k, img in enumerate(images):
        cv2.imwrite(str(root / f"rgb/{k:04d}.png"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        lines.append(tum.format_index_line(1.0 + k / 15, f"rgb/{k:04d}.png"))
    (root / "rgb.txt").write_text(tum.index_header("color") + "".join(lines))


def assert_close(fx, fy, cx, cy) -> None:
    assert abs(fx / K[0, 0] - 1) < 0.005 and abs(fy / K[1, 1] - 1) < 0.005, (fx, fy)
    assert abs(cx - K[0, 2]) < 0.5 and abs(cy - K[1, 2]) < 0.5, (cx, cy)


def lens_difference_px(intrinsics, distortion) -> float:
    """Largest disagreement [px] between the true and the estimated lens where the views showed
    the board densely (the middle half of the image; towards the corners the fit extrapolates): the coefficients
    trade off against each other (k2 with k3), the mapping they describe does not."""
    fx, fy, cx, cy = intrinsics
    K_est = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    v, u = np.mgrid[0.25 * H : 0.75 * H : 8, 0.25 * W : 0.75 * W : 8]
    grid = np.stack([u, v], -1).reshape(-1, 1, 2)
    true = cv2.undistortPoints(grid, K, DIST, P=K)
    est = cv2.undistortPoints(grid, K_est, np.asarray(distortion), P=K)
    return float(np.abs(true - est).max())


def test_checkerboard_recording_calibrates_within_half_a_percent(tmp_path):
    root = tmp_path / "board"
    write_recording(root, render_checker(16))
    (root / "intrinsics.txt").write_text("# fx fy cx cy\n500 500 320 240\n")
    r = rvdslam("calibrate", str(root), "--cols", "9", "--rows", "6", "--square-mm", "30")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "found in 16 of 16 images" in r.stdout and "reprojection error: RMS" in r.stdout
    values = tum.read_intrinsics(root / "intrinsics.txt")  # as tum_reader reads it
    assert_close(*values[:4])
    assert lens_difference_px(values[:4], values[4:]) < 0.5
    assert (root / "intrinsics.txt.orig").read_text().endswith("500 500 320 240\n")  # kept
    assert '"rms_reprojection_px"' in (root / "calibration.json").read_text()


def test_charuco_views_calibrate_within_half_a_percent():
    board = CHARUCO.charuco()
    ppm = 2000.0  # board image pixels per metre
    image = board.generateImage(
        (int(CHARUCO.cols * CHARUCO.square_m * ppm), int(CHARUCO.rows * CHARUCO.square_m * ppm)),
        marginSize=0,
    )
    centre = np.array([CHARUCO.cols / 2, CHARUCO.rows / 2, 0]) * CHARUCO.square_m
    views = []
    for R, t in poses(centre, 16, seed=5):
        gray = render_charuco_view(R, t, image, ppm)
        found = detect(gray, CHARUCO)
        assert found is not None
        views.append(found)
    cal = calibrate(views, (W, H))
    assert_close(*cal.intrinsics)
    assert cal.rms_px < 0.3
    assert lens_difference_px(cal.intrinsics, cal.distortion) < 0.5


def test_too_few_views_and_missing_recordings_are_reported(tmp_path, capsys):
    root = tmp_path / "blank"
    write_recording(root, [np.full((H, W), 128, np.uint8)] * 3)
    assert calibrate_command.main([str(root)]) == 1
    assert "0 view(s) showed the board" in capsys.readouterr().err
    assert not (root / "intrinsics.txt").exists()
    assert calibrate_command.main([str(tmp_path / "nowhere")]) == 2
    assert "rgb.txt: missing file" in capsys.readouterr().err


def test_board_corner_coordinates_are_row_by_row():
    pts = CHECKER.corners()
    assert pts.shape == (54, 3) and tuple(pts[1]) == pytest.approx((0.03, 0.0, 0.0))
    assert tuple(pts[9]) == pytest.approx((0.0, 0.03, 0.0))
