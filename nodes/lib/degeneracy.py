"""Which motion directions a depth view constrains: the point-to-plane information matrix of
the surface seen, its eigen-analysis, and the projection that keeps a prediction where the
data says nothing.

A surface of revolution seen along its axis (the rocket stage's end-on disc), a plane, or a
sphere leaves some directions of a depth-only alignment unobserved: any aligner returns noise
there (DIFODO slipped 20 deg of roll on the stage, issue 12). The information of a small
motion delta = (x y z rx ry rz) of the camera, `T @ exp(delta)` in the current camera frame,
is J^T W J over the view's points p with normals n, rows J = [n, p x n] and weights the
inverse variance of the sensor's depth noise at that depth. Eigen-directions whose
information (rotations scaled by a lever arm to metres) falls below `ratio` of the largest are
unconstrained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvdslam.nodes.lib import camera, se3

DIRECTIONS = ("x", "y", "z", "rx", "ry", "rz")


def axial_noise_m(z: float | np.ndarray) -> np.ndarray:
    """Standard deviation of structured-light depth at range z [m] (Nguyen et al. 2012,
    Kinect: 1.2 mm + 1.9 mm (z - 0.4 m)^2; 1.6 mm at 0.9 m, 6.0 mm at 2 m)."""
    return 0.0012 + 0.0019 * (np.asarray(z) - 0.4) ** 2


def point_to_plane_information(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """6x6 information of (x y z rx ry rz) from Nx3 points and unit normals (camera frame),
    each residual weighted by the inverse variance of the depth noise at its range."""
    J = np.concatenate([normals, np.cross(points, normals)], axis=1)
    w = 1.0 / axial_noise_m(points[:, 2]) ** 2
    return (J * w[:, None]).T @ J


def smoothed_depth(depth_m: np.ndarray, size: int) -> np.ndarray:
    """The mean depth over each `size` x `size` window whose pixels are all valid, else 0:
    normals of raw depth carry its noise into every direction of the information."""
    import cv2  # here, not at import: `rvdslam check` and `nodes` load no OpenCV

    z = np.asarray(depth_m, dtype=np.float32)
    valid = (z > 0).astype(np.float32)
    total = cv2.boxFilter(z * valid, -1, (size, size), normalize=False)
    count = cv2.boxFilter(valid, -1, (size, size), normalize=False)
    full = (count > size * size - 0.5) & (valid > 0)
    return np.where(full, total / np.maximum(count, 1.0), 0.0).astype(np.float32)


# Rendered 2 m views, weakest / strongest eigenvalue with raw normals -> normals of depth
# smoothed 5 x 5 (Kinect-like noise): sphere 2.2e-3 -> 8.4e-5 (noise-free 1.5e-4), upper stage
# end-on 2.6e-3 -> 1.1e-4; geo, box_wing, cubesat, debris 0.04-0.16 -> 0.022-0.11. Raw normals
# put the sphere at the 3e-3 threshold, so its frames were flagged at random.
SMOOTH_PX = 5


def surface_information(
    depth_m: np.ndarray, K: np.ndarray, stride: int = 4, max_normal_angle_deg: float = 80.0
) -> np.ndarray:
    """Point-to-plane information of a depth image (metres, 0 invalid), every `stride`-th
    pixel of the depth smoothed over SMOOTH_PX (`smoothed_depth`); normals by central
    differences, grazing ones (beyond `max_normal_angle_deg` from the ray: mostly depth
    edges) left out."""
    z = smoothed_depth(depth_m, SMOOTH_PX)[::stride, ::stride]
    z = np.where(z > 0, z, np.nan)
    Ks = K.astype(np.float64).copy()
    Ks[:2] /= stride
    Ks[:2, 2] += 0.5 / stride - 0.5  # pixel centres of the strided grid
    vertex = camera.vertex_map(z, Ks)
    normal = camera.normal_map(vertex)
    p, n = vertex.reshape(-1, 3), normal.reshape(-1, 3)
    ok = np.all(np.isfinite(n), axis=1)
    p, n = p[ok].astype(np.float64), n[ok].astype(np.float64)
    ray = p / np.linalg.norm(p, axis=1, keepdims=True)
    facing = np.abs(np.sum(ray * n, axis=1)) >= np.cos(np.radians(max_normal_angle_deg))
    return point_to_plane_information(p[facing], n[facing])


def view_extent(depth_m: np.ndarray, K: np.ndarray, stride: int = 4) -> tuple[np.ndarray, float]:
    """Centroid [m, camera frame] of a depth image's points and their RMS distance from it."""
    p = camera.backproject(depth_m, K[0, 0], K[1, 1], K[0, 2], K[1, 2], stride)
    if len(p) == 0:
        return np.zeros(3), 1.0
    c = p.mean(axis=0)
    return c, float(np.sqrt(np.mean(np.sum((p - c) ** 2, axis=1))))


def about_pivot(pivot: np.ndarray) -> np.ndarray:
    """A with delta = A delta_c: a motion about the camera from one about `pivot`."""
    A = np.eye(6)
    A[:3, 3:] = np.array(
        [[0, -pivot[2], pivot[1]], [pivot[2], 0, -pivot[0]], [-pivot[1], pivot[0], 0]]
    )
    return A


@dataclass(frozen=True)
class Constraint:
    """Eigen-analysis of an information matrix about a pivot (the view's centroid, so that
    turning the target and sliding it separate), rotations scaled by `lever_m` to metres:
    `values` ascending, `vectors` columns in those coordinates, `constrained` per
    eigen-direction."""

    values: np.ndarray
    vectors: np.ndarray
    constrained: np.ndarray
    pivot: np.ndarray
    lever_m: float

    @property
    def degenerate(self) -> bool:
        return not bool(np.all(self.constrained))

    def weakest(self) -> str:
        """The direction about the pivot (x .. rz) the weakest eigenvector leans on most."""
        return DIRECTIONS[int(np.argmax(np.abs(self.vectors[:, 0])))]

    def coordinates(self, delta: np.ndarray) -> np.ndarray:
        """`delta` (x y z rx ry rz about the camera) about the pivot, rotations scaled to
        metres: the coordinates `vectors` are in."""
        s = np.array([1.0, 1.0, 1.0, self.lever_m, self.lever_m, self.lever_m])
        return np.linalg.solve(about_pivot(self.pivot), delta) * s

    def observes_rotation(self, weakest_share: float) -> bool:
        """Whether the constrained directions fix any rotation: False when the unconstrained
        ones span every rotation (each turn, with some slide, is invisible: a bare sphere),
        measured by the smallest singular value of their rotation rows, below
        `weakest_share` (a flat face seen head-on leaves x, y and rz free: one rotation)."""
        weak = self.vectors[3:, ~self.constrained]
        if weak.shape[1] < 3:
            return True
        return float(np.linalg.svd(weak, compute_uv=False)[2]) < weakest_share

    def project(self, delta: np.ndarray) -> np.ndarray:
        """`delta` (x y z rx ry rz about the camera) without its unconstrained components."""
        s = np.array([1.0, 1.0, 1.0, self.lever_m, self.lever_m, self.lever_m])
        V = self.vectors[:, self.constrained]
        scaled = self.coordinates(delta)
        return about_pivot(self.pivot) @ ((V @ (V.T @ scaled)) / s)


def analyse(information: np.ndarray, pivot: np.ndarray, lever_m: float, ratio: float) -> Constraint:
    """Which eigen-directions of `information` (of x y z rx ry rz about the camera) carry at
    least `ratio` of the largest eigenvalue, motions taken about `pivot` with rotations as
    `lever_m` metres of surface motion per radian."""
    A = about_pivot(np.asarray(pivot, dtype=float))
    s = 1.0 / np.array([1.0, 1.0, 1.0, lever_m, lever_m, lever_m])
    H = (A.T @ information @ A) * s[:, None] * s[None, :]
    values, vectors = np.linalg.eigh(0.5 * (H + H.T))
    values = np.maximum(values, 0.0)
    constrained = values >= ratio * max(float(values[-1]), 1e-300)
    return Constraint(values, vectors, constrained, np.asarray(pivot, dtype=float), lever_m)


def keep_prediction(T_pred: np.ndarray, T_est: np.ndarray, constraint: Constraint) -> np.ndarray:
    """The estimate where the data constrains it, the prediction elsewhere:
    T_pred exp(P delta) with T_est = T_pred exp(delta) and P onto the constrained directions."""
    delta = se3.log(se3.inv(T_pred) @ T_est)
    return T_pred @ se3.exp(constraint.project(delta))
