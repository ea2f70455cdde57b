"""A rocket upper stage: a near-symmetric cylinder with a bell nozzle (`target: upper_stage`).

About 1 m long and 0.34 m across (a lab mock-up of a spent stage): a white tank with an aft
dome, a conical payload adapter forward, an engine bell aft. Its only departures from
symmetry about its axis are a cable tunnel along one side and two small attitude thruster pods
90 deg apart: seen end-on (a disc), roll about the axis is nearly invisible to depth. Body
frame: z the stage axis (forward +z), origin on the axis near the centre of mass.
"""

from __future__ import annotations

import open3d as o3d

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, box, lathe

# (r, z) profiles [m]: tank with aft dome, payload adapter, engine bell (open)
TANK = [(0.0, 0.36), (0.17, 0.36), (0.17, -0.26), (0.15, -0.31), (0.09, -0.34), (0.0, -0.35)]
ADAPTER = [(0.0, 0.47), (0.08, 0.47), (0.165, 0.36)]
BELL = [(0.035, -0.34), (0.04, -0.38), (0.07, -0.44), (0.10, -0.51), (0.12, -0.56)]


def upper_stage_mesh(seed: int = 0) -> SceneMesh:
    """The stage in its body frame (z the axis); `seed` is unused (the stage is man-made)."""
    del seed
    b = Builder()
    b.add("tank", lathe(TANK, 48), "paint_white")
    b.add("adapter", lathe(ADAPTER, 48), "aluminium")
    b.add("nozzle", lathe(BELL, 36), "charred")
    b.add("cable_tunnel", box(0.035, 0.02, 0.56), "boom", t=(0.178, 0.0, 0.05))
    for x, y in ((0.0, 0.185), (-0.185, 0.0)):
        b.add("thrusters", box(0.05, 0.05, 0.07), "thruster", t=(x, y, -0.22))
    ring = o3d.geometry.TriangleMesh.create_cylinder(0.175, 0.02, 48, 1)
    b.add("ring", ring, "aluminium", t=(0.0, 0.0, 0.25))
    return b.build()
