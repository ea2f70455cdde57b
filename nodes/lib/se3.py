"""SE(3) helpers on 4x4 homogeneous matrices (rotations through scipy)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def exp(xi: np.ndarray) -> np.ndarray:
    """Transform from a twist (vx vy vz wx wy wz), exact SE(3) exponential."""
    xi = np.asarray(xi, dtype=float)
    v, w = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    R = Rotation.from_rotvec(w).as_matrix()
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * W
    else:
        V = (
            np.eye(3)
            + (1 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * (W @ W)
        )
    return make(R, V @ v)


def log(T: np.ndarray) -> np.ndarray:
    """Twist (vx vy vz wx wy wz) of a transform, inverse of `exp`."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    theta = float(np.linalg.norm(w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-9:
        V_inv = np.eye(3) - 0.5 * W
    else:
        a = (1 - theta / 2 * np.cos(theta / 2) / np.sin(theta / 2)) / theta**2
        V_inv = np.eye(3) - 0.5 * W + a * (W @ W)
    return np.concatenate([V_inv @ T[:3, 3], w])


def rotation_angle(T: np.ndarray) -> float:
    """Rotation angle of a transform in radians."""
    c = (np.trace(T[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def to_tum(T: np.ndarray) -> np.ndarray:
    """`tx ty tz qx qy qz qw` of a transform."""
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat()])


def from_tum(v: np.ndarray) -> np.ndarray:
    """Transform from `tx ty tz qx qy qz qw` (the quaternion is normalised)."""
    v = np.asarray(v, dtype=float)
    return make(Rotation.from_quat(v[3:7]).as_matrix(), v[:3])
