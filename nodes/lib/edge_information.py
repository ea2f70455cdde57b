"""The information matrix of a cloud-to-cloud alignment, and which directions it constrains.

Open3D's `get_information_matrix_from_point_clouds` is point-to-point: it said a disc's roll
was constrained (issue 12: four edges wrong by 29 deg in all). This one is point-to-plane and
weighted by the sensor's depth noise, so an edge says what its data can tell.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rvdslam.nodes.lib import degeneracy, se3

if TYPE_CHECKING:
    import open3d as o3d

O3D_ORDER = [3, 4, 5, 0, 1, 2]  # (x y z rx ry rz) <-> Open3D's (rx ry rz x y z)


def edge_information(
    source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, max_dist: float, T: np.ndarray
) -> np.ndarray:
    """6x6 information of an alignment, in Open3D's order (rx ry rz x y z), point-to-plane.

    J^T W J with J = [q x n, n] over the source points q (in the target frame) within
    `max_dist` of a target point with normal n, W the depth noise's inverse variance relative
    to that at 1 m (so its scale stays Open3D's); a floor of 1e-6 of the largest eigenvalue
    keeps it invertible.
    """
    from scipy.spatial import cKDTree

    q = np.asarray(source.points) @ T[:3, :3].T + T[:3, 3]
    dist, idx = cKDTree(np.asarray(target.points)).query(q, k=1, distance_upper_bound=max_dist)
    hit = np.isfinite(dist)
    n = np.asarray(target.normals)[idx[hit]]
    H = degeneracy.point_to_plane_information(q[hit], n) * degeneracy.axial_noise_m(1.0) ** 2
    H = H[np.ix_(O3D_ORDER, O3D_ORDER)]
    return H + 1e-6 * max(float(np.linalg.eigvalsh(H)[-1]), 1e-12) * np.eye(6)


def constraint(
    info_o3d: np.ndarray, cloud: o3d.geometry.PointCloud, ratio: float
) -> degeneracy.Constraint:
    """`degeneracy.analyse` of an Open3D-ordered information matrix about `cloud`'s centroid,
    rotations scaled by the cloud's RMS radius."""
    info = info_o3d[np.ix_(O3D_ORDER, O3D_ORDER)]
    pts = np.asarray(cloud.points)
    c = pts.mean(axis=0)
    lever = float(np.sqrt(np.mean(np.sum((pts - c) ** 2, axis=1))))
    return degeneracy.analyse(info, c, lever, ratio)


def constrained_only(info_o3d: np.ndarray, weak: degeneracy.Constraint) -> np.ndarray:
    """`info_o3d` (Open3D order) without its unconstrained eigen-directions (`weak`, from
    `constraint`), floored as in `edge_information`: an edge then says nothing where its data
    says nothing, and the other edges (the tracker's steps) decide there."""
    return _directions(info_o3d, weak, weak.constrained)


def unconstrained_only(info_o3d: np.ndarray, weak: degeneracy.Constraint) -> np.ndarray:
    """The part of `info_o3d` in its unconstrained eigen-directions (`weak`), floored: what
    another source of the same motion may claim where this alignment is weak."""
    return _directions(info_o3d, weak, ~weak.constrained)


def _directions(info_o3d: np.ndarray, weak: degeneracy.Constraint, keep: np.ndarray) -> np.ndarray:
    """`info_o3d` in the eigen-directions `keep` of `weak` only, plus the usual floor."""
    info = info_o3d[np.ix_(O3D_ORDER, O3D_ORDER)]
    A = degeneracy.about_pivot(weak.pivot)  # the same pivot change as `analyse`
    s = np.array([1.0, 1.0, 1.0, weak.lever_m, weak.lever_m, weak.lever_m])
    V = weak.vectors[:, keep]
    H = (V * weak.values[keep]) @ V.T  # about the pivot, scaled
    M = s[:, None] * np.linalg.inv(A)  # a camera-frame delta in those coordinates
    kept = M.T @ H @ M
    floor = 1e-6 * max(float(np.linalg.eigvalsh(info)[-1]), 1e-12)
    kept = kept + floor * np.eye(6)
    return kept[np.ix_(O3D_ORDER, O3D_ORDER)]


def keep_guess(T: np.ndarray, guess: np.ndarray, weak: degeneracy.Constraint) -> np.ndarray:
    """`T` (an alignment T_target_source) where `weak` (about the target's cloud) says its data
    constrains it, `guess` elsewhere: the correction of the guess, taken in the target's
    frame where the information's points are, without its unconstrained components."""
    return se3.exp(weak.project(se3.log(T @ se3.inv(guess)))) @ guess
