"""Geometry of the RACOON scene: a generic GEO satellite mock-up and the static lab background.

The mock-up follows the thesis (about 60 x 70 x 100 cm: bus plus solar wings) with the
asymmetric details that make depth-only tracking possible: an off-centre antenna dish, a star
tracker with its baffle on one face, three (not four) thruster pods, a radiator on one side
and wings tilted differently about their booms. Body frame: x along the wings (1.0 m span),
y through the radiator face, z the spin axis (0.7 m high); origin at the bus centre, which is
also the spin centre.

Every triangle carries a material index (`SceneMesh.material`), so the renderer can shade and
give depth noise per part. The bus is MLI: gold, specular, with crinkles (its faces are fine
grids jittered by a few millimetres along the normal, as wrinkled foil is).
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


class _Builder:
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


def _box(sx: float, sy: float, sz: float) -> o3d.geometry.TriangleMesh:
    """An axis-aligned box centred at the origin."""
    return o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, -sz / 2))


def _grid_box(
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


def _paraboloid(radius: float, depth: float, rings: int = 8, sectors: int = 36):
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


def _along(direction: np.ndarray) -> np.ndarray:
    """Rotation taking +z to `direction`."""
    d = np.asarray(direction, dtype=float)
    d /= np.linalg.norm(d)
    rot, _ = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])
    return rot.as_matrix()


def satellite_mesh(seed: int = 0) -> SceneMesh:
    """The mock-up in its body frame (x wings, z spin axis, origin at the bus centre)."""
    rng = np.random.default_rng(seed)
    b = _Builder()
    bx, by, bz = 0.36, 0.36, 0.40
    b.add("bus", _grid_box((bx, by, bz), 10, 0.003, rng), "mli_gold")
    b.add("radiator", _box(0.28, 0.008, 0.30), "radiator", t=(0.0, by / 2 + 0.004, -0.02))
    # launch adapter ring and apogee engine below the bus
    ring = o3d.geometry.TriangleMesh.create_cylinder(0.11, 0.04, 32)
    b.add("adapter", ring, "aluminium", t=(0.0, 0.0, -bz / 2 - 0.02))
    nozzle = o3d.geometry.TriangleMesh.create_cone(0.06, 0.11, 24)
    b.add("engine", nozzle, "thruster", R=_along([0, 0, -1]), t=(0.0, 0.0, -bz / 2 - 0.04))
    # solar wings: a boom and two hinged panels each side, tilted differently about the boom
    for side, tilt in ((1.0, np.deg2rad(-12.0)), (-1.0, np.deg2rad(28.0))):
        R = Rotation.from_rotvec([tilt, 0.0, 0.0]).as_matrix()
        boom = o3d.geometry.TriangleMesh.create_cylinder(0.012, 0.08, 12)
        b.add("booms", boom, "boom", R=_along([side, 0, 0]), t=(side * (bx / 2 + 0.04), 0, 0))
        for k, x0 in enumerate((0.26, 0.385)):
            xc = side * (x0 + 0.0575)
            b.add("panels", _box(0.115, 0.012, 0.36), "panel_back", R=R, t=(xc, 0.0, 0.0))
            # a 3 x 6 grid of cells on the front (+y) face of each panel
            for i in range(3):
                for j in range(6):
                    c = np.array([xc + (i - 1) * 0.036, 0.0068, (j - 2.5) * 0.057])
                    if k == 1 and side < 0 and (i, j) == (2, 5):
                        continue  # a missing cell: one more asymmetry
                    b.add("cells", _box(0.033, 0.002, 0.053), "solar_cell", R=R, t=R @ c)
    # antenna dish on a mast, off-centre on the top face, looking up and towards +y
    mast_top = np.array([0.07, -0.03, bz / 2 + 0.07])
    mast = o3d.geometry.TriangleMesh.create_cylinder(0.018, 0.07, 16)
    b.add("mast", mast, "aluminium", t=(0.07, -0.03, bz / 2 + 0.035))
    axis = np.array([0.0, 0.35, 1.0])
    Rd = _along(axis)
    b.add("dish", _paraboloid(0.15, 0.05), "dish", R=Rd, t=mast_top)
    feed_dir = Rd @ np.array([0.0, 0.0, 1.0])
    strut = o3d.geometry.TriangleMesh.create_cylinder(0.006, 0.11, 8)
    b.add("feed", strut, "boom", R=Rd, t=mast_top + feed_dir * 0.055)
    b.add("feed", _box(0.035, 0.035, 0.03), "sensor", R=Rd, t=mast_top + feed_dir * 0.115)
    # three thruster pods (the fourth corner is empty)
    for x, y, z in ((0.15, -0.15, 0.17), (-0.15, -0.15, -0.17), (0.15, 0.15, -0.17)):
        b.add("thrusters", _box(0.05, 0.05, 0.05), "thruster", t=(x, y, z))
        cone = o3d.geometry.TriangleMesh.create_cone(0.018, 0.04, 12)
        out = np.array([np.sign(x), np.sign(y), 0.0])
        b.add("thrusters", cone, "aluminium", R=_along(-out), t=np.array([x, y, z]) + 0.065 * out)
    # star tracker with its baffle on the -y face, sun sensor, omni antenna rod
    st = np.array([-0.09, -by / 2 - 0.04, 0.11])
    b.add("star_tracker", _box(0.07, 0.08, 0.08), "sensor", t=st)
    baffle_dir = np.array([-0.3, -1.0, 0.4])
    Rb = _along(baffle_dir)
    baffle = o3d.geometry.TriangleMesh.create_cylinder(0.032, 0.08, 20)
    b.add("star_tracker", baffle, "sensor", R=Rb, t=st + Rb @ np.array([0, 0, 0.07]))
    b.add("sun_sensor", _box(0.045, 0.02, 0.045), "aluminium", t=(0.10, -by / 2 - 0.01, -0.12))
    rod = o3d.geometry.TriangleMesh.create_cylinder(0.006, 0.16, 8)
    b.add("omni", rod, "boom", t=(-0.15, 0.13, bz / 2 + 0.08))
    return b.build()


def lab_background(distance_m: float = 2.0) -> SceneMesh:
    """The static lab in the camera frame (x right, y down, z forward) for a target centred at
    `(0, 0, distance_m)`: the support stand behind and below the target, a wall covered with
    black cloth 1.6 m behind it, and the floor 1.6 m below the optical axis (beyond the
    thesis box filter's z_max = 2.3 m even in the bottom image row)."""
    b = _Builder()
    wall_z = distance_m + 1.6
    floor_y = 1.6
    b.add("wall", _box(8.0, 6.0, 0.02), "cloth", t=(0.0, floor_y - 3.0, wall_z + 0.01))
    b.add("floor", _box(8.0, 0.02, wall_z + 0.5), "floor", t=(0.0, floor_y + 0.01, wall_z / 2))
    # stand: base plate, column and a horizontal arm to the back of the rotary mount
    sz = distance_m + 0.55
    b.add("stand", _box(0.6, 0.03, 0.6), "stand", t=(0.0, floor_y - 0.015, sz))
    top_y = 0.12
    col_h = floor_y - top_y
    b.add("stand", _box(0.10, col_h, 0.10), "stand", t=(0.0, top_y + col_h / 2, sz))
    b.add("stand", _box(0.08, 0.08, 0.30), "stand", t=(0.0, top_y + 0.04, sz - 0.15))
    # lab truss across the top of the view (cut away by the box filter's v_min)
    b.add("truss", _box(6.0, 0.15, 0.15), "stand", t=(0.0, -1.45, distance_m + 1.0))
    return b.build()
