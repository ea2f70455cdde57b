"""Sensor buffers as the libraries deliver them, turned into `RGBDFrame` pieces.

Pure array code, shared by the live sources and tested without any device: lens models to
OpenCV distortion, Kinect v2 depth/colour/IR buffers (libfreenect2's `Registration.apply`
output), and Open3D's Azure Kinect `RGBDImage`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rvdslam.nodes.lib import tum

KINECT2_DEPTH_SIZE = (424, 512)  # (height, width) of libfreenect2's depth, IR and registered
KINECT2_MAX_DEPTH_MM = 65535.0


def opencv_distortion(model: str, coeffs: list[float] | np.ndarray) -> np.ndarray | None:
    """OpenCV (k1 k2 p1 p2 k3) coefficients of a RealSense lens model; None when there are none.

    librealsense's `brown_conrady` is OpenCV's model with the same order; `none` and all-zero
    coefficients mean an undistorted image. Other models (`inverse_brown_conrady` of some
    colour imagers, `kannala_brandt4` of fisheyes) have no OpenCV 5-term equivalent.
    """
    c = np.asarray(coeffs, dtype=float).ravel()[:5]
    if model.endswith("none") or not np.any(c):
        return None
    if model.endswith(".brown_conrady") or model == "brown_conrady":
        return c
    raise ValueError(f"lens model {model} has no OpenCV equivalent; use an undistorted stream")


@dataclass(frozen=True)
class Kinect2Params:
    """The IR (depth) camera's intrinsics as libfreenect2's `IrCameraParams` holds them."""

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV order k1 k2 p1 p2 k3."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])


def _check(name: str, a: np.ndarray, shape: tuple[int, ...], dtype: type) -> None:
    if a.shape != shape or a.dtype != dtype:
        raise ValueError(
            f"{name}: expected {shape} {np.dtype(dtype).name}, got {a.shape} {a.dtype.name}"
        )


def kinect2_depth(undistorted_mm: np.ndarray) -> np.ndarray:
    """libfreenect2's undistorted depth (424x512 float32 mm, 0 invalid) as uint16 mm."""
    _check("depth", undistorted_mm, KINECT2_DEPTH_SIZE, np.float32)
    d = np.nan_to_num(undistorted_mm, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d), 0, KINECT2_MAX_DEPTH_MM).astype(np.uint16)


def kinect2_color(registered_bgrx: np.ndarray) -> np.ndarray:
    """libfreenect2's registered colour (424x512x4 uint8 BGRX, on the depth grid) as RGB."""
    import cv2

    _check("registered colour", registered_bgrx, (*KINECT2_DEPTH_SIZE, 4), np.uint8)
    return cv2.cvtColor(registered_bgrx, cv2.COLOR_BGRA2RGB)


def kinect2_ir(ir: np.ndarray, params: Kinect2Params) -> np.ndarray:
    """libfreenect2's IR (424x512 float32, 0-65535) as uint16, undistorted onto the depth grid.

    libfreenect2 undistorts depth in `Registration.apply` but hands IR out raw; the same
    Brown model (`IrCameraParams`) maps it onto the undistorted depth pixels.
    """
    import cv2

    _check("ir", ir, KINECT2_DEPTH_SIZE, np.float32)
    flat = cv2.undistort(ir, params.K, params.distortion)
    return np.clip(np.rint(flat), 0, 65535).astype(np.uint16)


def azure_rgbd(color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's Azure Kinect `RGBDImage` arrays (HxWx3 uint8 RGB, HxW uint16 mm) checked.

    With `enable_align_depth_to_color` the depth is already on the colour grid; the two must
    have the same size.
    """
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"colour: expected HxWx3 uint8, got {color.shape} {color.dtype.name}")
    if depth.dtype != np.uint16 or depth.shape != color.shape[:2]:
        raise ValueError(
            f"depth: expected {color.shape[:2]} uint16 (aligned to colour), "
            f"got {depth.shape} {depth.dtype.name}"
        )
    return np.ascontiguousarray(color), np.ascontiguousarray(depth)


def kinect2_rgbd(
    undistorted_mm: np.ndarray,
    registered_bgrx: np.ndarray | None,
    ir: np.ndarray | None,
    params: Kinect2Params,
) -> dict[str, object]:
    """The `RGBDFrame` fields of one libfreenect2 frame set after `Registration.apply`.

    Everything is on the undistorted depth grid, so the intrinsics are the IR camera's and
    there is no distortion left (what the thesis's framework recorded).
    """
    return {
        "depth": kinect2_depth(undistorted_mm),
        "color": None if registered_bgrx is None else kinect2_color(registered_bgrx),
        "ir": None if ir is None else kinect2_ir(ir, params),
        "depth_scale": 1000.0,
        "fx": params.fx,
        "fy": params.fy,
        "cx": params.cx,
        "cy": params.cy,
        "distortion": None,
    }


def camera_intrinsics(p: Any) -> tuple[tuple[float, ...], np.ndarray | None]:
    """fx fy cx cy of params with `fx fy cx cy intrinsics` fields (params over the file) and the
    file's distortion; a clear error when neither gives all four."""
    given = [p.fx, p.fy, p.cx, p.cy]
    values = tum.read_intrinsics(p.intrinsics) if p.intrinsics else None
    if values is None and any(v is None for v in given):
        raise ValueError(
            "Open3D's AzureKinectSensor does not report the calibration: set intrinsics "
            "(an intrinsics.txt, e.g. from `rvdslam calibrate`) or fx, fy, cx, cy"
        )
    K = tuple(float(g if g is not None else values[i]) for i, g in enumerate(given))
    distortion = values[4:] if values is not None and len(values) > 4 else None
    return K, distortion
