"""The domain's message types: RGB-D frames, poses, meshes and point clouds.

They subclass the runtime's `Message`, which registers them by class name for the codec.
Arrays received from the bus are read-only views into the payload: copy before writing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvdslam.runtime.messages import Message


@dataclass(kw_only=True)
class RGBDFrame(Message):
    """One RGB-D frame: colour HxWx3 uint8 RGB, depth HxW uint16 in `1/depth_scale` m."""

    depth: np.ndarray
    color: np.ndarray | None = None
    depth_scale: float = 1000.0
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    distortion: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
    ir: np.ndarray | None = None
    raw_depth: np.ndarray | None = None
    raw_color: np.ndarray | None = None

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def depth_m(self) -> np.ndarray:
        """Depth in metres as float32 (0 where invalid)."""
        return self.depth.astype(np.float32) * np.float32(1.0 / self.depth_scale)


@dataclass(kw_only=True)
class PosedFrame(RGBDFrame):
    """A frame with the tracker's estimate of `T_map_camera`, as mappers consume it."""

    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    tracking_ok: bool = True
    quality: float = float("nan")


@dataclass(kw_only=True)
class Pose(Message):
    """A 4x4 `T_map_camera` estimate with optional 6x6 covariance (x y z rx ry rz).

    `degenerate`: the view left some motion direction unconstrained, where the tracker's
    motion model carried the pose; `information`: 6x6 information of the frame's motion
    (x y z rx ry rz, current camera frame), if the tracker measured it.
    """

    T: np.ndarray = field(default_factory=lambda: np.eye(4))
    covariance: np.ndarray | None = None
    tracking_ok: bool = True
    quality: float = float("nan")
    gt_pose: np.ndarray | None = None
    degenerate: bool = False
    information: np.ndarray | None = None


@dataclass(kw_only=True)
class Mesh(Message):
    """A triangle mesh: vertices Nx3 float, triangles Mx3 int, optional colours Nx3 in [0, 1]."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None


@dataclass(kw_only=True)
class PointCloud(Message):
    """Points Nx3 float with optional colours Nx3 in [0, 1] and normals Nx3."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None


@dataclass(kw_only=True)
class StereoPair(Message):
    """Left and right images (HxW or HxWx3 uint8, unrectified) with the pair's calibration:
    each camera's 3x3 matrix and OpenCV distortion, and the right camera's pose in the left
    one's frame as OpenCV's stereoCalibrate gives it (x_right = R x_left + T, T in metres)."""

    left: np.ndarray
    right: np.ndarray
    K_left: np.ndarray
    K_right: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    T: np.ndarray = field(default_factory=lambda: np.array([-0.12, 0.0, 0.0]))
    dist_left: np.ndarray | None = None
    dist_right: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
