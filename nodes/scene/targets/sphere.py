"""A near-featureless sphere (`target: sphere`): the hard case of the library.

A white sphere 0.6 m across with one feature, a 9 cm launch-adapter stub on its equator.
What depth can observe: the sphere's centre, so translation (here the centre is fixed in the
camera frame: the camera's gt motion is pure rotation about it). What it cannot: rotation about
any axis through the centre leaves a sphere's surface where it is, so without the stub the
attitude is unobservable and a depth-only tracker can only report "no rotation"; with the stub,
rotation is observable only while the stub is in view (roughly half of each revolution about
an axis in the image plane, and while it is not behind the sphere). Colour helps no more: the
paint is uniform and the shading follows the fixed light, not the body. Body frame: z the
nominal spin axis, the stub on +x, origin at the centre.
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
