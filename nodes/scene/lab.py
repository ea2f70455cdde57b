"""The static lab around the target: support stand, cloth-covered wall, floor, a truss."""

from __future__ import annotations

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, box


def lab_background(distance_m: float = 2.0) -> SceneMesh:
    """The static lab in the camera frame (x right, y down, z forward) for a target centred at
    `(0, 0, distance_m)`: the support stand behind and below the target, a wall covered with
    black cloth 1.6 m behind it, and the floor 1.6 m below the optical axis (beyond the
    thesis box filter's z_max = 2.3 m even in the bottom image row)."""
    b = Builder()
    wall_z = distance_m + 1.6
    floor_y = 1.6
    b.add("wall", box(8.0, 6.0, 0.02), "cloth", t=(0.0, floor_y - 3.0, wall_z + 0.01))
    b.add("floor", box(8.0, 0.02, wall_z + 0.5), "floor", t=(0.0, floor_y + 0.01, wall_z / 2))
    # stand: base plate, column and a horizontal arm to the back of the rotary mount
    sz = distance_m + 0.55
    b.add("stand", box(0.6, 0.03, 0.6), "stand", t=(0.0, floor_y - 0.015, sz))
    top_y = 0.12
    col_h = floor_y - top_y
    b.add("stand", box(0.10, col_h, 0.10), "stand", t=(0.0, top_y + col_h / 2, sz))
    b.add("stand", box(0.08, 0.08, 0.30), "stand", t=(0.0, top_y + 0.04, sz - 0.15))
    # lab truss across the top of the view (cut away by the box filter's v_min)
    b.add("truss", box(6.0, 0.15, 0.15), "stand", t=(0.0, -1.45, distance_m + 1.0))
    return b.build()
