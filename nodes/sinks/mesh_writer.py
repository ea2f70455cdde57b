"""Mesh writer (thesis 2-13): PLY, STL, OBJ, OFF, glTF via Open3D; VTK/VTU via meshio.

The file extension selects the format. PLY keeps vertex colours and normals; STL has neither
(facet normals are computed, as the format requires); VTK files carry colours and normals as
point data.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import Mesh
from rvdslam.nodes.sinks.latest_file import LatestFileParams, LatestFileWriter

if TYPE_CHECKING:
    import open3d as o3d

OPEN3D_SUFFIXES = (".ply", ".stl", ".obj", ".off", ".gltf", ".glb")
MESHIO_SUFFIXES = {".vtk": "vtk", ".vtu": "vtu"}


class MeshWriterParams(LatestFileParams):
    suffixes = OPEN3D_SUFFIXES + tuple(MESHIO_SUFFIXES)

    path: str = Field("mesh.ply", description="output file (.ply .stl .obj .vtk ...), run folder")


def writable(a: np.ndarray, dtype: type) -> np.ndarray:
    """An Nx3 C-contiguous writeable array (Open3D's vectors refuse the bus's read-only views)."""
    return np.require(np.asarray(a, dtype=dtype).reshape(-1, 3), requirements=["C", "W"])


def to_open3d(msg: Mesh) -> o3d.geometry.TriangleMesh:
    """A legacy Open3D mesh of a Mesh message."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(writable(msg.vertices, np.float64)),
        o3d.utility.Vector3iVector(writable(msg.triangles, np.int32)),
    )
    if msg.colors is not None and len(msg.colors) == len(msg.vertices):
        mesh.vertex_colors = o3d.utility.Vector3dVector(writable(msg.colors, np.float64))
    if msg.normals is not None and len(msg.normals) == len(msg.vertices):
        mesh.vertex_normals = o3d.utility.Vector3dVector(writable(msg.normals, np.float64))
    return mesh


def write_mesh(path: Path, msg: Mesh) -> None:
    """Write a Mesh message to `path` in the format its extension names."""
    suffix = path.suffix.lower()
    if suffix in MESHIO_SUFFIXES:
        import meshio  # here: importing it costs `rvdslam nodes` 0.2-0.5 s (measured)

        point_data: dict[str, np.ndarray] = {}
        if msg.colors is not None and len(msg.colors) == len(msg.vertices):
            point_data["colors"] = np.asarray(msg.colors, dtype=np.float32)
        if msg.normals is not None and len(msg.normals) == len(msg.vertices):
            point_data["normals"] = np.asarray(msg.normals, dtype=np.float32)
        meshio.write(
            path,
            meshio.Mesh(
                np.asarray(msg.vertices, dtype=np.float64).reshape(-1, 3),
                [("triangle", np.asarray(msg.triangles, dtype=np.int64).reshape(-1, 3))],
                point_data=point_data,
            ),
            file_format=MESHIO_SUFFIXES[suffix],
        )
        return
    import open3d as o3d  # here: `rvdslam check` loads this module without Open3D

    mesh = to_open3d(msg)
    if suffix == ".stl":
        mesh.compute_triangle_normals()
    if not o3d.io.write_triangle_mesh(str(path), mesh, print_progress=False):
        raise OSError(f"Open3D could not write {path}")


def read_back_counts(path: Path) -> tuple[int, int]:
    """Vertices and triangles of a mesh file as a reader sees them (0, 0 if unreadable)."""
    suffix = path.suffix.lower()
    if suffix in MESHIO_SUFFIXES:
        import meshio

        try:
            m = meshio.read(path, file_format=MESHIO_SUFFIXES[suffix])
        except Exception:  # meshio raises many types; any parse failure is an incomplete file
            return 0, 0
        return len(m.points), sum(len(c.data) for c in m.cells if c.type == "triangle")
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(path))
    return len(m.vertices), len(m.triangles)


class MeshWriter(LatestFileWriter):
    """Write the latest mesh to PLY/STL/OBJ (Open3D) or VTK (meshio), atomically."""

    Params = MeshWriterParams
    inputs = {"mesh": Mesh}

    def setup(self) -> None:
        super().setup()
        self.vertices = self.triangles = 0

    def write(self, path: Path, msg: Mesh) -> None:
        write_mesh(path, msg)
        self.vertices, self.triangles = len(msg.vertices), len(msg.triangles)

    def check(self, path: Path, msg: Mesh) -> str | None:
        """Read the file back: as many triangles (and, but for STL, vertices) as sent."""
        vertices, triangles = read_back_counts(path)
        want_t = len(np.asarray(msg.triangles).reshape(-1, 3))
        want_v = len(np.asarray(msg.vertices).reshape(-1, 3))
        if triangles != want_t:
            return f"read back {triangles} of {want_t} triangles"
        if path.suffix.lower() != ".stl" and vertices != want_v:  # STL repeats corners
            return f"read back {vertices} of {want_v} vertices"
        return None

    def summary(self) -> dict[str, Any]:
        return {
            **super().summary(),
            "vertices": self.vertices,
            "triangles": self.triangles,
        }
