"""A near-featureless sphere (`target: sphere`): the hard case of the library.

A white sphere 0.6 m across with one feature, a 9 cm launch-adapter stub on its equator.
What depth can observe: where the centre is relative to the camera - 3 of the 6 degrees of
freedom. What it cannot: rotation about any axis through the centre leaves a sphere's surface
where it is, and in the map (body) frame that rotation also carries the camera round the
target on a sphere of its distance, so the camera's position on that sphere is lost with the
attitude. A depth-only tracker can only report "no rotation" on the bare sphere (its ATE then
grows with the arc turned); with the stub the rotation is observable while the stub is in view
(roughly half of each turn). Colour helps no more: the paint is uniform and the shading follows
the fixed light, not the body. Body frame: z the nominal spin axis, the stub on +x, origin at
the centre.
"""

from __future__ import annotations

import open3d as o3d

from rvdslam.nodes.scene.mesh import Builder, SceneMesh, along

RADIUS = 0.30


def sphere_mesh(seed: int = 0) -> SceneMesh:
    """The sphere in its body frame; `seed` is unused."""
    del seed
    b = Builder()
    # resolution 32: facets about 3 cm, flat to within 0.3 mm of the sphere (under the noise)
    b.add("sphere", o3d.geometry.TriangleMesh.create_sphere(RADIUS, 32), "paint_white")
    stub = o3d.geometry.TriangleMesh.create_cylinder(0.045, 0.06, 24, 1)
    b.add("stub", stub, "aluminium", R=along([1, 0, 0]), t=(RADIUS + 0.02, 0.0, 0.0))
    return b.build()
