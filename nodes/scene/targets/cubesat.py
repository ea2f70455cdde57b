"""A 6U cubesat with deployed solar panels (`target: cubesat`).

A 12 x 24 x 34 cm bus (aluminium frame, corner rails, body-mounted cells on one face, a camera
lens and a UHF whip antenna) and two wings of two panels each, hinged at the back edges and
deployed unevenly (one flat, one bent back 20 deg at its hinge): about 1 m span. Small bus,
large thin panels: most of the depth is the panels, seen edge-on twice per revolution. Body
frame: x along the wings, z the bus's long axis, origin at the bus centre.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, along, box

BUS = (0.12, 0.24, 0.34)
PANEL = (0.22, 0.004, 0.32)  # one panel: width along the wing, thickness, height


def _wing(b: Builder, side: float, bend_deg: float) -> None:
    """Two panels from the bus's back edge on `side` (+1 or -1 along x), the outer one bent
    back by `bend_deg` about its hinge."""
    hx, hy = side * BUS[0] / 2, BUS[1] / 2  # hinge on the back (+y) edge
    Rb = Rotation.from_rotvec([0.0, 0.0, -side * np.deg2rad(bend_deg)]).as_matrix()
    hinge2 = np.array([hx + side * PANEL[0], hy, 0.0])
    for k, (R, origin) in enumerate(((np.eye(3), np.array([hx, hy, 0.0])), (Rb, hinge2))):
        c = origin + R @ np.array([side * PANEL[0] / 2, 0.0, 0.0])
        b.add("panels", box(*PANEL), "panel_back", R=R, t=c)
        for i in range(2):
            for j in range(3):
                if k == 1 and side > 0 and (i, j) == (1, 2):
                    continue  # one cell missing: an asymmetry
                cell = np.array([side * (i - 0.5) * 0.1, -0.003, (j - 1) * 0.1])
                b.add("cells", box(0.095, 0.002, 0.095), "solar_cell", R=R, t=c + R @ cell)


def cubesat_mesh(seed: int = 0) -> SceneMesh:
    """The cubesat in its body frame; `seed` is unused."""
    del seed
    b = Builder()
    bx, by, bz = BUS
    b.add("bus", box(bx - 0.01, by - 0.01, bz), "aluminium")
    for x in (-1, 1):
        for y in (-1, 1):
            rail = box(0.0085, 0.0085, bz + 0.014)
            b.add("rails", rail, "boom", t=(x * (bx / 2 - 0.004), y * (by / 2 - 0.004), 0.0))
    for j in range(3):  # body-mounted cells on the front (-y) face
        b.add("cells", box(0.09, 0.002, 0.1), "solar_cell", t=(0.0, -by / 2, (j - 1) * 0.105))
    _wing(b, 1.0, 0.0)
    _wing(b, -1.0, 20.0)
    lens = o3d.geometry.TriangleMesh.create_cylinder(0.03, 0.05, 24, 1)
    b.add("camera", lens, "sensor", t=(0.02, -0.05, bz / 2 + 0.025))
    whip = o3d.geometry.TriangleMesh.create_cylinder(0.003, 0.26, 6, 1)
    b.add("antenna", whip, "boom", R=along([0.3, 0.0, 1.0]), t=(-0.02, 0.08, bz / 2 + 0.12))
    return b.build()
