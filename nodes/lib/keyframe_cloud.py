"""Key-frame clouds for the pose graph: a depth image's down-sampled points with normals, and
the overlap of a frame with a key frame.

The stride comes from a pixel budget, so a 640x480 frame costs about what a 512x424 one does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rvdslam.nodes.lib import camera
from rvdslam.nodes.lib.messages import RGBDFrame

if TYPE_CHECKING:
    import open3d as o3d


def stride_for(frame: RGBDFrame, pixels: int) -> int:
    """The pixel stride that leaves about `pixels` grid points of the frame (at least 1)."""
    return max(1, round(float(np.sqrt(frame.width * frame.height / pixels))))


def points(frame: RGBDFrame, stride: int, depth_max: float) -> np.ndarray:
    """Nx3 points in the camera frame of every `stride`-th pixel with depth in (0, depth_max)."""
    z = frame.depth_m()
    z = np.where(z < depth_max, z, 0.0)
    return camera.backproject(z, frame.fx, frame.fy, frame.cx, frame.cy, stride)


def keyframe_cloud(
    frame: RGBDFrame, stride: int, voxel_size: float, depth_max: float, max_points: int
) -> o3d.geometry.PointCloud:
    """The key frame's voxel-down-sampled cloud with normals facing the camera, at most about
    `max_points`: a larger scene gets a coarser voxel (a surface's points fall with the square
    of the voxel). The 640x480 room at 1 cm gave 40k points, and key-frame ICP on them was
    nearly all of the pose graph's time (3 Hz of CPU); the library targets give 1-10k.

    Normals by a k-d tree search (3 voxels, 20 neighbours) after the voxel grid: normals by
    central differences on the pixel grid were cheaper (25 against 150 ms a 640x480 frame)
    but noisy, and made the model tracker's key-frame edges on the cubesat worse than its
    odometry (0.43 against 0.36 deg mean error; 0.23 deg with the k-d tree).
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points(frame, stride, depth_max)))
    down = pcd.voxel_down_sample(voxel_size)
    if len(down.points) > max_points:
        down = pcd.voxel_down_sample(voxel_size * float(np.sqrt(len(down.points) / max_points)))
    pcd = down
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_size, max_nn=20))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd


def median_depth(cloud: o3d.geometry.PointCloud) -> float:
    """Median range of a camera-frame cloud [m] (1 m for an empty one)."""
    z = np.asarray(cloud.points)[:, 2]
    return float(np.median(z)) if len(z) else 1.0


def overlap(frame: RGBDFrame, key: RGBDFrame, T_key_frame: np.ndarray, tol: float = 0.02) -> float:
    """Share of the frame's valid pixels (every 4th) that land on the key frame's surface."""
    pts = points(frame, 4, 10.0)
    if len(pts) == 0:
        return 0.0
    q = camera.transform(T_key_frame, pts)
    z = q[:, 2]
    front = z > 1e-3
    uv = np.rint(camera.project(q[front], key.fx, key.fy, key.cx, key.cy)).astype(int)
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (u < key.width) & (v >= 0) & (v < key.height)
    zk = key.depth[v[inside], u[inside]].astype(np.float64) / key.depth_scale
    hit = (zk > 0) & (np.abs(zk - z[front][inside]) < tol)
    return float(np.count_nonzero(hit)) / len(pts)
