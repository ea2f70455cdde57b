"""Point cloud writer: PLY (also PCD, XYZ variants) via Open3D, atomically replaced."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import PointCloud
from rvdslam.nodes.sinks.latest_file import LatestFileParams, LatestFileWriter
from rvdslam.nodes.sinks.mesh_writer import writable


class PointCloudWriterParams(LatestFileParams):
    suffixes = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts")

    path: str = Field("cloud.ply", description="output file (.ply .pcd .xyz ...), run folder")


def write_cloud(path: Path, msg: PointCloud) -> None:
    """Write a PointCloud message to `path` in the format its extension names."""
    import open3d as o3d  # here: `rvdslam check` loads this module without Open3D

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(writable(msg.points, np.float64)))
    if msg.colors is not None and len(msg.colors) == len(msg.points):
        pcd.colors = o3d.utility.Vector3dVector(writable(msg.colors, np.float64))
    if msg.normals is not None and len(msg.normals) == len(msg.points):
        pcd.normals = o3d.utility.Vector3dVector(writable(msg.normals, np.float64))
    if not o3d.io.write_point_cloud(str(path), pcd, print_progress=False):
        raise OSError(f"Open3D could not write {path}")


class PointCloudWriter(LatestFileWriter):
    """Write the latest point cloud to PLY (Open3D), atomically."""

    Params = PointCloudWriterParams
    inputs = {"cloud": PointCloud}

    def setup(self) -> None:
        super().setup()
        self.points = 0

    def write(self, path: Path, msg: PointCloud) -> None:
        write_cloud(path, msg)
        self.points = len(msg.points)

    def check(self, path: Path, msg: PointCloud) -> str | None:
        """Read the file back: as many points as sent."""
        import open3d as o3d

        got = len(o3d.io.read_point_cloud(str(path)).points)
        want = len(np.asarray(msg.points).reshape(-1, 3))
        return None if got == want else f"read back {got} of {want} points"

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), "points": self.points}
