"""Box filter, depth range and undistortion: exact bounds, subclass kept, raw images on request."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.filters.depth_range import DepthRange
from rvdslam.nodes.filters.undistort import Undistort
from rvdslam.nodes.lib.messages import PosedFrame, RGBDFrame

W, H = 512, 424
FX, FY, CX, CY = 366.2, 366.2, 259.7, 202.2  # the thesis's Kinect v2 (table 6-4)


def frame(depth: np.ndarray | None = None, cls=RGBDFrame, **kw) -> RGBDFrame:
    d = np.full((H, W), 1500, np.uint16) if depth is None else depth
    color = np.full((*d.shape, 3), 200, np.uint8)
    for a in (d, color):
        a.flags.writeable = False  # as messages arrive from the bus
    return cls(seq=3, stamp=0.2, depth=d, color=color, fx=FX, fy=FY, cx=CX, cy=CY, **kw)


def test_box_filter_defaults_are_the_thesis_values() -> None:
    p = BoxFilter().params
    assert (p.u_min, p.u_max, p.v_min, p.v_max) == (40, 450, 100, 424)
    assert (p.z_min, p.z_max) == (0.0, 2.3)


def test_box_filter_pixel_bounds_are_inclusive_and_exact() -> None:
    out = BoxFilter(u_min=40, u_max=450, v_min=100, v_max=300).process("frames", frame())
    d = out["frames"].depth
    kept = d > 0
    cols = np.nonzero(kept.any(axis=0))[0]
    rows = np.nonzero(kept.any(axis=1))[0]
    assert (cols[0], cols[-1]) == (40, 450)
    assert (rows[0], rows[-1]) == (100, 300)
    assert kept[100:301, 40:451].all()  # every pixel inside kept, unchanged
    assert (d[100:301, 40:451] == 1500).all()
    assert kept.sum() == (301 - 100) * (451 - 40)  # nothing outside
    # colour blacked exactly where depth was cut
    c = out["frames"].color
    assert (c[~kept] == 0).all() and (c[kept] == 200).all()


def test_box_filter_depth_bounds_are_inclusive_in_metres() -> None:
    d = np.zeros((H, W), np.uint16)
    d[200, 100:106] = [499, 500, 501, 2299, 2300, 2301]  # mm
    out = BoxFilter(u_min=0, u_max=W - 1, v_min=0, v_max=H - 1, z_min=0.5, z_max=2.3).process(
        "frames", frame(d)
    )
    np.testing.assert_array_equal(out["frames"].depth[200, 100:106], [0, 500, 501, 2299, 2300, 0])
    assert out["frames"].depth.sum() == 500 + 501 + 2299 + 2300
    # scale 5000 units/m (TUM): 2.3 m is 11500 units
    d2 = np.zeros((H, W), np.uint16)
    d2[0, :3] = [11499, 11500, 11501]
    out2 = BoxFilter(u_min=0, v_min=0, z_max=2.3).process(
        "frames", frame(d2).replace(depth_scale=5000.0)
    )
    np.testing.assert_array_equal(out2["frames"].depth[0, :3], [11499, 11500, 0])


def test_box_filter_keeps_subclass_and_fields_and_colour_when_asked() -> None:
    pose = np.eye(4)
    pose[0, 3] = 1.0
    f = frame(cls=PosedFrame, pose=pose, tracking_ok=False)
    out = BoxFilter(blank_color=False).process("frames", f)["frames"]
    assert isinstance(out, PosedFrame)
    assert out.tracking_ok is False and out.seq == 3 and out.fx == FX
    np.testing.assert_array_equal(out.pose, pose)
    assert out.color is f.color  # untouched
    assert out.raw_depth is None and out.raw_color is None  # keep_raw off by default


def test_keep_raw_keeps_the_first_unfiltered_images_through_a_chain() -> None:
    f = frame()
    a = BoxFilter(keep_raw=True).process("frames", f)["frames"]
    b = DepthRange(z_max=1.0, keep_raw=True).process("frames", a)["frames"]
    assert a.raw_depth is f.depth and a.raw_color is f.color
    assert b.raw_depth is f.depth and b.raw_color is f.color  # the sensor's, not a's
    assert (b.depth == 0).all() and (a.depth > 0).any()


def test_box_filter_blanks_a_larger_colour_image_through_the_resized_mask() -> None:
    d = np.zeros((H, W), np.uint16)
    d[100:200, 50:150] = 1500  # kept
    d[300:320, 300:320] = 3000  # beyond z_max: cut, so its colour goes black
    f = frame(d)
    color = np.full((2 * H, 2 * W, 3), 200, np.uint8)  # colour at twice the depth's size
    box = BoxFilter(u_min=0, u_max=W - 1, v_min=0, v_max=H - 1)
    out = box.process("frames", f.replace(color=color))["frames"]
    assert out.color.shape == color.shape
    assert (out.color[600:640, 600:640] == 0).all()  # the cut pixels, scaled
    assert (out.color[200:400, 100:300] == 200).all() and (out.color[0:10, 0:10] == 200).all()
    assert (out.color == 0).sum() == 40 * 40 * 3


def test_a_box_outside_the_image_cuts_everything() -> None:
    out = BoxFilter(u_min=600, u_max=700).process("frames", frame())["frames"]  # W is 512
    assert not out.depth.any() and not out.color.any()


def test_box_filter_rejects_crossed_bounds() -> None:
    with pytest.raises(ValidationError, match="u_min must not exceed u_max"):
        BoxFilter(u_min=300, u_max=200)
    with pytest.raises(ValidationError):
        BoxFilter(z_max=-1.0)


def test_depth_range_only_cuts_depth() -> None:
    d = np.tile(np.arange(W, dtype=np.uint16) * 10, (H, 1))  # 0 .. 5110 mm along u
    out = DepthRange(z_min=1.0, z_max=2.0).process("frames", frame(d))["frames"]
    kept = out.depth > 0
    assert kept.sum() == H * 101  # 1000, 1010, ..., 2000 mm
    assert out.depth[kept].min() == 1000 and out.depth.max() == 2000
    assert out.color is not None and (out.color == 200).all()  # colour kept by default
    blanked = DepthRange(z_min=1.0, z_max=2.0, blank_color=True).process("frames", frame(d))
    c = blanked["frames"].color
    assert (c[:, 1:100] == 0).all() and (c[:, 100:201] == 200).all() and (c[:, 201:] == 0).all()
    assert (c[:, 0] == 200).all()  # invalid depth (0) is not cut: colour stays


def _distorted_dots(D: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Depth image with a 3x3 dot where each 3D point lands through the distorted lens."""
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), frame().K, D)
    depth = np.zeros((H, W), np.uint16)
    for (u, v), z in zip(uv.reshape(-1, 2), pts[:, 2], strict=True):
        ui, vi = int(round(u)), int(round(v))
        depth[vi - 1 : vi + 2, ui - 1 : ui + 2] = int(z * 1000)
    return depth


def test_undistort_moves_points_to_the_pinhole_projection() -> None:
    D = np.array([0.09, -0.27, 0.001, -0.002, 0.09])  # Kinect v2-like
    xs, ys = np.meshgrid(np.linspace(-0.9, 0.9, 5), np.linspace(-0.7, 0.7, 4))
    pts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 1.5)], axis=1)
    pts[:, 2] += np.arange(len(pts)) * 0.01  # a distinct depth per dot
    f = frame(_distorted_dots(D, pts), distortion=D)
    out = Undistort().process("frames", f)["frames"]
    assert out.distortion is None and (out.fx, out.cx) == (FX, CX)
    # nearest-neighbour: no depth value that was not in the input
    assert set(np.unique(out.depth)) <= set(np.unique(f.depth))
    ideal = np.stack([FX * pts[:, 0] / pts[:, 2] + CX, FY * pts[:, 1] / pts[:, 2] + CY], axis=1)
    errors = []
    for (u, v), z in zip(ideal, pts[:, 2], strict=True):
        vv, uu = np.nonzero(out.depth == int(z * 1000))
        assert len(uu), f"dot at depth {z} lost"
        errors.append(np.hypot(uu.mean() - u, vv.mean() - v))
        # without undistortion the dot would be far off at the corners
    assert max(errors) < 1.0  # px
    vv, uu = np.nonzero(f.depth == int(pts[0, 2] * 1000))
    assert np.hypot(uu.mean() - ideal[0, 0], vv.mean() - ideal[0, 1]) > 5.0


def test_undistort_param_overrides_frame_and_no_distortion_passes_through() -> None:
    D = np.array([0.09, -0.27, 0.001, -0.002, 0.09])
    f = frame(distortion=D)
    same = Undistort(distortion=[0.0, 0.0, 0.0, 0.0]).process("frames", f)["frames"]
    assert same.depth is f.depth and same.distortion is None
    plain = Undistort().process("frames", frame())["frames"]  # no distortion anywhere
    assert plain.depth is not None and (plain.depth == 1500).all()
    moved = Undistort(distortion=list(D)).process("frames", frame())["frames"]
    assert (moved.depth == 0).any()  # the corners are resampled from outside the image
    assert moved.color is not None and moved.color.shape == (H, W, 3)
