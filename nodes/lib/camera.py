"""Pinhole camera helpers: back-projection and projection with per-frame intrinsics."""

from __future__ import annotations

import numpy as np


def backproject(
    depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float, stride: int = 1
) -> np.ndarray:
    """Nx3 camera-frame points (optical frame) of every valid (> 0) depth pixel."""
    z = depth_m[::stride, ::stride]
    v, u = np.nonzero(z > 0)
    zz = z[v, u].astype(np.float64)
    u = u * stride
    v = v * stride
    return np.stack([(u - cx) / fx * zz, (v - cy) / fy * zz, zz], axis=1)


def project(points: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Nx2 pixel coordinates (u, v) of Nx3 camera-frame points."""
    z = points[:, 2]
    return np.stack([fx * points[:, 0] / z + cx, fy * points[:, 1] / z + cy], axis=1)


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to Nx3 points."""
    return points @ T[:3, :3].T + T[:3, 3]


def vertex_map(z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """HxWx3 float32 camera-frame points of a depth image in metres (NaN depth stays NaN)."""
    h, w = z.shape
    x = (np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0])
    y = (np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1])
    return np.stack([x[None, :] * z, y[:, None] * z, z], axis=-1)


def normal_map(vertex: np.ndarray) -> np.ndarray:
    """Unit normals of a vertex map by central differences (NaN at borders and holes)."""
    normal = np.full_like(vertex, np.nan)
    du = vertex[1:-1, 2:] - vertex[1:-1, :-2]
    dv = vertex[2:, 1:-1] - vertex[:-2, 1:-1]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal[1:-1, 1:-1] = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return normal
