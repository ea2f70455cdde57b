"""A box-wing satellite with one wing and an antenna boom (`target: box_wing`).

A 40 x 34 x 44 cm MLI bus with a single solar wing of two panels on a yoke (+x) and, on the
other side, a 0.32 m boom with a magnetometer box at its tip; a dish on the -y face. Strongly
asymmetric, so every view constrains the pose, but the centre of mass (the body origin, about
which it turns) is off the bus centre towards the wing. Body frame: x along the wing, z up.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, along, box, grid_box, paraboloid

BUS = (0.40, 0.34, 0.44)
OFFSET = np.array([-0.06, 0.0, 0.0])  # bus centre from the centre of mass (the wing's mass)


def box_wing_mesh(seed: int = 0) -> SceneMesh:
    """The satellite in its body frame; `seed` jitters the MLI crinkles."""
    rng = np.random.default_rng(seed)
    b = Builder()
    bx, by, bz = BUS
    o = OFFSET
    b.add("bus", grid_box(BUS, 10, 0.003, rng), "mli_gold", t=o)
    b.add("radiator", box(0.30, 0.008, 0.34), "radiator", t=o + (0.0, by / 2 + 0.004, 0.0))
    yoke = o3d.geometry.TriangleMesh.create_cylinder(0.012, 0.12, 12, 1)
    b.add("yoke", yoke, "boom", R=along([1, 0, 0]), t=o + (bx / 2 + 0.06, 0.0, 0.0))
    R = Rotation.from_rotvec([np.deg2rad(-20.0), 0.0, 0.0]).as_matrix()  # wing turned to a sun
    for k in range(2):
        xc = o[0] + bx / 2 + 0.12 + 0.095 + k * 0.195
        b.add("wing", box(0.19, 0.012, 0.38), "panel_back", R=R, t=(xc, 0.0, 0.0))
        for i in range(2):
            for j in range(4):
                c = np.array([xc + (i - 0.5) * 0.09, 0.0068, (j - 1.5) * 0.09])
                b.add("cells", box(0.085, 0.002, 0.085), "solar_cell", R=R, t=R @ c)
    boom_dir = np.array([-1.0, -0.3, 0.5]) / np.linalg.norm([-1.0, -0.3, 0.5])
    root = o + (-bx / 2, -0.05, 0.1)
    boom = o3d.geometry.TriangleMesh.create_cylinder(0.01, 0.32, 10, 1)
    b.add("boom", boom, "boom", R=along(boom_dir), t=root + boom_dir * 0.16)
    b.add("magnetometer", box(0.06, 0.04, 0.04), "sensor", t=root + boom_dir * 0.34)
    Rd = along([0.0, -1.0, 0.2])
    b.add("dish", paraboloid(0.13, 0.045), "dish", R=Rd, t=o + (0.05, -by / 2 - 0.03, -0.05))
    mast = o3d.geometry.TriangleMesh.create_cylinder(0.015, 0.03, 12, 1)
    b.add("dish_mast", mast, "aluminium", R=Rd, t=o + (0.05, -by / 2 - 0.015, -0.05))
    return b.build()
