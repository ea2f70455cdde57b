"""The reference target: a generic GEO satellite mock-up (`target: geo`, the default).

The mock-up follows the thesis (about 60 x 70 x 100 cm: bus plus solar wings) with the
asymmetric details that make depth-only tracking possible: an off-centre antenna dish, a star
tracker with its baffle on one face, three (not four) thruster pods, a radiator on one side
and wings tilted differently about their booms. Body frame: x along the wings (1.0 m span),
y through the radiator face, z the spin axis (0.7 m high); origin at the bus centre, which is
also the spin centre.

The bus is MLI: gold, specular, with crinkles (its faces are fine grids jittered by a few
millimetres along the normal, as wrinkled foil is).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, along, box, grid_box, paraboloid


def satellite_mesh(seed: int = 0) -> SceneMesh:
    """The mock-up in its body frame (x wings, z spin axis, origin at the bus centre)."""
    rng = np.random.default_rng(seed)
    b = Builder()
    bx, by, bz = 0.36, 0.36, 0.40
    b.add("bus", grid_box((bx, by, bz), 10, 0.003, rng), "mli_gold")
    b.add("radiator", box(0.28, 0.008, 0.30), "radiator", t=(0.0, by / 2 + 0.004, -0.02))
    # launch adapter ring and apogee engine below the bus
    ring = o3d.geometry.TriangleMesh.create_cylinder(0.11, 0.04, 32)
    b.add("adapter", ring, "aluminium", t=(0.0, 0.0, -bz / 2 - 0.02))
    nozzle = o3d.geometry.TriangleMesh.create_cone(0.06, 0.11, 24)
    b.add("engine", nozzle, "thruster", R=along([0, 0, -1]), t=(0.0, 0.0, -bz / 2 - 0.04))
    # solar wings: a boom and two hinged panels each side, tilted differently about the boom
    for side, tilt in ((1.0, np.deg2rad(-12.0)), (-1.0, np.deg2rad(28.0))):
        R = Rotation.from_rotvec([tilt, 0.0, 0.0]).as_matrix()
        boom = o3d.geometry.TriangleMesh.create_cylinder(0.012, 0.08, 12)
        b.add("booms", boom, "boom", R=along([side, 0, 0]), t=(side * (bx / 2 + 0.04), 0, 0))
        for k, x0 in enumerate((0.26, 0.385)):
            xc = side * (x0 + 0.0575)
            b.add("panels", box(0.115, 0.012, 0.36), "panel_back", R=R, t=(xc, 0.0, 0.0))
            # a 3 x 6 grid of cells on the front (+y) face of each panel
            for i in range(3):
                for j in range(6):
                    c = np.array([xc + (i - 1) * 0.036, 0.0068, (j - 2.5) * 0.057])
                    if k == 1 and side < 0 and (i, j) == (2, 5):
                        continue  # a missing cell: one more asymmetry
                    b.add("cells", box(0.033, 0.002, 0.053), "solar_cell", R=R, t=R @ c)
    # antenna dish on a mast, off-centre on the top face, looking up and towards +y
    mast_top = np.array([0.07, -0.03, bz / 2 + 0.07])
    mast = o3d.geometry.TriangleMesh.create_cylinder(0.018, 0.07, 16)
    b.add("mast", mast, "aluminium", t=(0.07, -0.03, bz / 2 + 0.035))
    axis = np.array([0.0, 0.35, 1.0])
    Rd = along(axis)
    b.add("dish", paraboloid(0.15, 0.05), "dish", R=Rd, t=mast_top)
    feed_dir = Rd @ np.array([0.0, 0.0, 1.0])
    strut = o3d.geometry.TriangleMesh.create_cylinder(0.006, 0.11, 8)
    b.add("feed", strut, "boom", R=Rd, t=mast_top + feed_dir * 0.055)
    b.add("feed", box(0.035, 0.035, 0.03), "sensor", R=Rd, t=mast_top + feed_dir * 0.115)
    # three thruster pods (the fourth corner is empty)
    for x, y, z in ((0.15, -0.15, 0.17), (-0.15, -0.15, -0.17), (0.15, 0.15, -0.17)):
        b.add("thrusters", box(0.05, 0.05, 0.05), "thruster", t=(x, y, z))
        cone = o3d.geometry.TriangleMesh.create_cone(0.018, 0.04, 12)
        out = np.array([np.sign(x), np.sign(y), 0.0])
        b.add("thrusters", cone, "aluminium", R=along(-out), t=np.array([x, y, z]) + 0.065 * out)
    # star tracker with its baffle on the -y face, sun sensor, omni antenna rod
    st = np.array([-0.09, -by / 2 - 0.04, 0.11])
    b.add("star_tracker", box(0.07, 0.08, 0.08), "sensor", t=st)
    baffle_dir = np.array([-0.3, -1.0, 0.4])
    Rb = along(baffle_dir)
    baffle = o3d.geometry.TriangleMesh.create_cylinder(0.032, 0.08, 20)
    b.add("star_tracker", baffle, "sensor", R=Rb, t=st + Rb @ np.array([0, 0, 0.07]))
    b.add("sun_sensor", box(0.045, 0.02, 0.045), "aluminium", t=(0.10, -by / 2 - 0.01, -0.12))
    rod = o3d.geometry.TriangleMesh.create_cylinder(0.006, 0.16, 8)
    b.add("omni", rod, "boom", t=(-0.15, 0.13, bz / 2 + 0.08))
    return b.build()
