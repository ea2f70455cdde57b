"""An irregular debris fragment, deterministic from the seed (`target: debris`).

A chunk about 55 x 40 x 26 cm: an ellipsoid with low-frequency bumps, cut by five random
fracture planes (flat broken faces with sharp edges), partly charred, plus a torn, bent plate
still attached to it. No symmetry and no man-made straight lines except the plate. The same
seed always gives the same fragment; another seed gives another one. Body frame: origin near
the centre of mass, axes along the chunk's long, middle and short extents.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from rvdslam.nodes.scene.mesh import Builder, SceneMesh

SEMI_AXES = np.array([0.27, 0.20, 0.13])


def _chunk(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The broken chunk: a bumpy ellipsoid clipped by random planes."""
    s = o3d.geometry.TriangleMesh.create_sphere(1.0, 24)
    v, t = np.asarray(s.vertices).copy(), np.asarray(s.triangles).copy()
    bumps = np.ones(len(v))
    for _ in range(6):  # low-frequency radial bumps
        k = rng.normal(size=3) * rng.uniform(1.5, 3.5)
        bumps += rng.uniform(0.03, 0.08) * np.sin(v @ k + rng.uniform(0, 2 * np.pi))
    v = v * bumps[:, None] * SEMI_AXES
    for _ in range(5):  # fracture planes: push everything beyond a plane back onto it
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = rng.uniform(0.55, 0.8) * np.abs(n) @ SEMI_AXES
        v -= np.clip(v @ n - d, 0.0, None)[:, None] * n
    return v, t


def _plate(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A torn sheet, bent about its length, with a ragged free edge."""
    nu, nv = 12, 8
    u, w = np.meshgrid(np.linspace(0, 0.28, nu), np.linspace(0, 0.16, nv), indexing="ij")
    w = w * (1 + 0.25 * rng.uniform(-1, 1, (nu, 1)) * (w / 0.16) ** 2)  # ragged edge
    bend = 0.9 * (w / 0.16) ** 2 * 0.16
    p = np.stack([u - 0.14, 0.02 + 0.5 * bend, 0.10 + w], -1).reshape(-1, 3)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([a.ravel(), b.ravel(), c.ravel(), d.ravel()], 1)
    t = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return p, t


def debris_mesh(seed: int = 0) -> SceneMesh:
    """The fragment for `seed`, in its body frame."""
    rng = np.random.default_rng([seed, 12])
    v, t = _chunk(rng)
    c = v[t].mean(axis=1)
    charred = np.sin(c @ rng.normal(size=3) * 12.0) > 0.2  # scorched patches
    b = Builder()
    b.add("chunk", (v, t[~charred]), "aluminium")
    b.add("charred", (v, t[charred]), "charred")
    b.add("plate", _plate(rng), "panel_back")
    mesh = b.build()
    mesh.vertices -= mesh.vertices.mean(axis=0)  # origin near the centre of mass
    return mesh
