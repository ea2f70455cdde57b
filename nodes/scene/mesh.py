"""Triangle meshes with a material per triangle, and the primitives the scene's bodies are built of.

Every triangle carries a material index (`SceneMesh.material`), so the renderer can shade and
give depth noise per part. `Builder` collects parts (Open3D primitives or raw arrays, placed by
a rotation and a translation) into one `SceneMesh`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Material:
    """Surface appearance: colour albedo (RGB 0..1), Blinn-Phong specular, near-IR reflectivity."""

    name: str
    albedo: tuple[float, float, float]
    specular: float = 0.0  # strength of the specular lobe
    shininess: float = 20.0  # Blinn-Phong exponent
    ir: float = 0.5  # reflectivity at the Kinect's 860 nm: weak returns are noisy or lost
    mli: bool = False  # multi-layer insulation: crinkled, strongly specular foil


MATERIALS: tuple[Material, ...] = (
    Material("mli_gold", (0.85, 0.62, 0.22), specular=1.4, shininess=60.0, ir=0.75, mli=True),
    Material("radiator", (0.88, 0.88, 0.86), specular=0.25, shininess=15.0, ir=0.8),
    Material("solar_cell", (0.06, 0.09, 0.30), specular=0.9, shininess=120.0, ir=0.35),
    Material("panel_back", (0.55, 0.55, 0.52), specular=0.1, shininess=10.0, ir=0.6),
    Material("boom", (0.62, 0.62, 0.65), specular=0.6, shininess=40.0, ir=0.6),
    Material("dish", (0.93, 0.93, 0.90), specular=0.15, shininess=10.0, ir=0.85),
    Material("thruster", (0.28, 0.28, 0.30), specular=0.7, shininess=50.0, ir=0.45),
    Material("sensor", (0.05, 0.05, 0.06), specular=0.3, shininess=30.0, ir=0.25),
    Material("aluminium", (0.72, 0.72, 0.75), specular=0.8, shininess=70.0, ir=0.7),
    # lab background
    Material("cloth", (0.025, 0.025, 0.03), specular=0.0, ir=0.06),
    Material("stand", (0.32, 0.33, 0.36), specular=0.3, shininess=20.0, ir=0.55),
    Material("floor", (0.42, 0.41, 0.40), specular=0.05, shininess=8.0, ir=0.5),
    # the other library targets (appended: existing indices stay)
    Material("paint_white", (0.90, 0.90, 0.87), specular=0.2, shininess=12.0, ir=0.85),
    Material("charred", (0.14, 0.12, 0.11), specular=0.35, shininess=25.0, ir=0.3),
)
MATERIAL_INDEX: dict[str, int] = {m.name: i for i, m in enumerate(MATERIALS)}


@dataclass
class SceneMesh:
    """Triangles with a material index each (into `MATERIALS`)."""

    vertices: np.ndarray  # (N, 3) float64
    triangles: np.ndarray  # (M, 3) int32
    material: np.ndarray  # (M,) int16
    parts: dict[str, int] = field(default_factory=dict)  # part name -> triangle count

    def to_o3d(self) -> o3d.geometry.TriangleMesh:
        """An Open3D mesh with per-vertex colours from the materials (for writing PLY)."""
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices), o3d.utility.Vector3iVector(self.triangles)
        )
        albedo = np.array([m.albedo for m in MATERIALS])
        colors = np.zeros((len(self.vertices), 3))
        colors[self.triangles.ravel()] = np.repeat(albedo[self.material], 3, axis=0)
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors)
        mesh.compute_triangle_normals()
        mesh.compute_vertex_normals()
        return mesh

    def transformed(self, T: np.ndarray) -> SceneMesh:
        """The same mesh moved by a 4x4 transform."""
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        return SceneMesh(v, self.triangles, self.material, dict(self.parts))


class Builder:
    """Collects parts (Open3D primitives or raw arrays) into one `SceneMesh`."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.m: list[np.ndarray] = []
        self.parts: dict[str, int] = {}
        self.n = 0

    def add(
        self,
        name: str,
        part: o3d.geometry.TriangleMesh | tuple[np.ndarray, np.ndarray],
        material: str,
        R: np.ndarray | None = None,
        t: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    ) -> None:
        if isinstance(part, o3d.geometry.TriangleMesh):
            v, tri = np.asarray(part.vertices), np.asarray(part.triangles)
        else:
            v, tri = part
        v = np.asarray(v, dtype=float)
        if R is not None:
            v = v @ np.asarray(R).T
        v = v + np.asarray(t, dtype=float)
        self.v.append(v)
        self.t.append(np.asarray(tri, dtype=np.int32) + self.n)
        self.m.append(np.full(len(tri), MATERIAL_INDEX[material], dtype=np.int16))
        self.parts[name] = self.parts.get(name, 0) + len(tri)
        self.n += len(v)

    def build(self) -> SceneMesh:
        return SceneMesh(
            np.concatenate(self.v), np.concatenate(self.t), np.concatenate(self.m), self.parts
        )


def box(sx: float, sy: float, sz: float) -> o3d.geometry.TriangleMesh:
    """An axis-aligned box centred at the origin."""
    return o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, -sz / 2))


def grid_box(
    size: tuple[float, float, float], n: int, jitter: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A box centred at the origin whose faces are n x n grids; interior grid vertices move
    by up to `jitter` along the face normal (MLI crinkles). Edge vertices stay put: no cracks."""
    half = np.asarray(size, dtype=float) / 2
    verts, tris = [], []
    s = np.linspace(-1.0, 1.0, n + 1)
    a, b = np.meshgrid(s, s, indexing="ij")
    interior = (np.abs(a) < 1) & (np.abs(b) < 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack(
        [idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()], 1
    )
    base = 0
    for axis in range(3):
        u_ax, v_ax = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            p = np.zeros(((n + 1) ** 2, 3))
            p[:, axis] = sign * half[axis] + sign * interior.ravel() * rng.uniform(
                -jitter, jitter, (n + 1) ** 2
            )
            p[:, u_ax] = a.ravel() * half[u_ax]
            p[:, v_ax] = b.ravel() * half[v_ax]
            q = quads + base
            t = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            e = p[t[0] - base]
            if np.cross(e[1] - e[0], e[2] - e[0])[axis] * sign < 0:  # make normals point out
                t = t[:, [0, 2, 1]]
            verts.append(p)
            tris.append(t)
            base += len(p)
    return np.concatenate(verts), np.concatenate(tris)


def paraboloid(radius: float, depth: float, rings: int = 8, sectors: int = 36):
    """A dish opening towards +z, vertex at the origin."""
    r = np.linspace(0.0, radius, rings + 1)[1:]
    phi = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    rr, pp = np.meshgrid(r, phi, indexing="ij")
    z = depth * (rr / radius) ** 2
    rim = np.stack([rr * np.cos(pp), rr * np.sin(pp), z], -1).reshape(-1, 3)
    v = np.concatenate([np.zeros((1, 3)), rim])
    ring = lambda i, j: 1 + i * sectors + (j % sectors)  # noqa: E731
    tris = [[0, ring(0, j), ring(0, j + 1)] for j in range(sectors)]
    for i in range(rings - 1):
        for j in range(sectors):
            a, b, c, d = ring(i, j), ring(i + 1, j), ring(i + 1, j + 1), ring(i, j + 1)
            tris += [[a, b, c], [a, c, d]]
    return v, np.array(tris)


def along(direction: np.ndarray) -> np.ndarray:
    """Rotation taking +z to `direction`."""
    d = np.asarray(direction, dtype=float)
    d /= np.linalg.norm(d)
    rot, _ = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])
    return rot.as_matrix()


def lathe(profile: np.ndarray | list, sectors: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A surface of revolution about z through the profile points `(r, z)`, in order; a point
    with r = 0 is a pole (one vertex). Open where the profile ends off the axis."""
    prof = np.asarray(profile, dtype=float)
    phi = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray] = []  # vertex indices of each profile point, `sectors` long
    for r, z in prof:
        n = 1 if r == 0 else sectors
        start = sum(len(v) for v in verts)
        ring = np.stack([r * np.cos(phi[:n]), r * np.sin(phi[:n]), np.full(n, z)], 1)
        verts.append(ring)
        rings.append(np.resize(np.arange(start, start + n), sectors))
    tris = []
    for a, b in zip(rings[:-1], rings[1:], strict=True):
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        for t in (np.stack([a, b, b1], 1), np.stack([a, b1, a1], 1)):
            tris.append(t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])])
    return np.concatenate(verts), np.concatenate(tris)
