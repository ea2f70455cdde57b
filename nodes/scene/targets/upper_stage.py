"""A rocket upper stage: a near-symmetric cylinder with a bell nozzle (`target: upper_stage`).

About 1 m long and 0.34 m across (a lab mock-up of a spent stage): a white tank with an aft
dome, a conical payload adapter forward, an engine bell aft. Its only departures from
symmetry about its axis are a cable tunnel along one side and two small attitude thruster pods
90 deg apart: seen end-on (a disc), roll about the axis is nearly invisible to depth. Body
frame: x the stage axis (forward +x), origin on the axis near the centre of mass; z, the
nominal spin axis, is across the stage: a flat spin, end over end, the stable spin of a spent
stage (its major axis), which shows the camera the stage end-on twice per turn. (Spinning
about its own axis instead, the stage would look still but for the tunnel and pods, a case
the sphere covers.)
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, along, box, lathe

AXIS = along([1.0, 0.0, 0.0])  # the profiles below are about z; the stage lies along x

# (r, z) profiles [m]: tank with aft dome, payload adapter, engine bell (open)
TANK = [(0.0, 0.36), (0.17, 0.36), (0.17, -0.26), (0.15, -0.31), (0.09, -0.34), (0.0, -0.35)]
ADAPTER = [(0.0, 0.47), (0.08, 0.47), (0.165, 0.36)]
BELL = [(0.035, -0.34), (0.04, -0.38), (0.07, -0.44), (0.10, -0.51), (0.12, -0.56)]


def upper_stage_mesh(seed: int = 0) -> SceneMesh:
    """The stage in its body frame (x the axis); `seed` is unused (the stage is man-made)."""
    del seed
    b = Builder()
    R = AXIS
    b.add("tank", lathe(TANK, 48), "paint_white", R=R)
    b.add("adapter", lathe(ADAPTER, 48), "aluminium", R=R)
    b.add("nozzle", lathe(BELL, 36), "charred", R=R)
    b.add("cable_tunnel", box(0.035, 0.02, 0.56), "boom", R=R, t=R @ np.array([0.178, 0, 0.05]))
    for x, y in ((0.0, 0.185), (-0.185, 0.0)):
        pod = box(0.05, 0.05, 0.07)
        b.add("thrusters", pod, "thruster", R=R, t=R @ np.array([x, y, -0.22]))
    ring = o3d.geometry.TriangleMesh.create_cylinder(0.175, 0.02, 48, 1)
    b.add("ring", ring, "aluminium", R=R, t=R @ np.array([0.0, 0.0, 0.25]))
    return b.build()
