"""TSDF mapper: fuses posed frames into a voxel-block TSDF and emits its mesh (thesis 2-10/2-11).

The thesis used fastfusion (8^3 voxel bricks, weighted running average, marching cubes); this
is the same scheme on Open3D's VoxelBlockGrid through `rvdslam.nodes.lib.tsdf_volume`, the module
the frame-to-model tracker shares.
"""

from __future__ import annotations

import time
from typing import Any

from pydantic import Field

from rvdslam.nodes.lib.depth_check import range_warning
from rvdslam.nodes.lib.messages import Mesh, PointCloud, PosedFrame
from rvdslam.nodes.lib.tsdf_params import VolumeParams
from rvdslam.runtime.node import Emitted, Processor


class TsdfParams(VolumeParams):
    mesh_every_frames: int = Field(
        0, ge=0, description="emit a mesh every N integrated frames (0: only at the end) [frames]"
    )
    mesh_every_s: float = Field(
        0.0, ge=0, description="emit a mesh at most this often, wall clock (0: off) [s]"
    )
    cloud: bool = Field(False, description="emit a point cloud of the surface with each mesh")


class Tsdf(Processor):
    """TSDF fusion of posed frames (Open3D voxel blocks); emits mesh and point cloud."""

    Params = TsdfParams
    inputs = {"frames": PosedFrame}
    outputs = {"mesh": Mesh, "cloud": PointCloud}
    params: TsdfParams

    def setup(self) -> None:
        from rvdslam.nodes.lib.tsdf_volume import TsdfVolume  # Open3D: on build, not on load

        self.volume = TsdfVolume.from_params(self.params)
        self.frames_skipped = 0
        self.meshes_emitted = 0
        self.integrate_s = 0.0
        self.mesh_s = 0.0
        self.vertices = self.triangles = 0
        self._since_mesh = 0  # frames integrated since the last mesh
        self._last_mesh_time = time.monotonic()
        self._last = (0, 0.0)  # seq and stamp of the last integrated frame

    def process(self, port: str, msg: PosedFrame) -> Emitted:
        if not msg.tracking_ok:
            self.frames_skipped += 1
            return None
        if self.volume.frames_integrated == 0:  # a wrong scale or range shows in the first frame
            warning = range_warning(msg, 0.0, self.params.depth_max, f"{self.ctx.name}'s depth_max")
            if warning:
                self.ctx.log.warning("%s: %s", self.ctx.name, warning)
        t0 = time.perf_counter()
        self.fuse(msg)
        self.integrate_s += time.perf_counter() - t0
        self._since_mesh += 1
        self._last = (msg.seq, msg.stamp)
        p = self.params
        due = (p.mesh_every_frames and self._since_mesh >= p.mesh_every_frames) or (
            p.mesh_every_s and time.monotonic() - self._last_mesh_time >= p.mesh_every_s
        )
        return self._emit() if due else None

    def fuse(self, frame: PosedFrame) -> None:
        """Integrate one posed frame at its pose (colour if the params ask for it)."""
        self.volume.integrate(
            frame.depth,
            frame.color if self.params.color else None,
            (frame.fx, frame.fy, frame.cx, frame.cy),
            frame.pose,
            frame.depth_scale,
        )

    def finish(self) -> Emitted:
        """The final mesh, unless the last one already holds every integrated frame."""
        if self.volume.frames_integrated == 0:
            self.ctx.log.warning("%s: no frame integrated, no mesh", self.ctx.name)
            return None
        return self._emit() if self._since_mesh else None

    def close(self) -> None:
        """Free the volume once the final mesh is out: it is not held while the sinks work."""
        self.volume.release()

    def _emit(self) -> list[tuple[str, Any]]:
        t0 = time.perf_counter()
        m = self.volume.extract_mesh()
        seq, stamp = self._last
        if len(m.vertices) == 0:  # fewer fused frames than weight_threshold: nothing to show
            self.ctx.log.warning("%s: the model has no surface yet, no mesh", self.ctx.name)
            return []
        out: list[tuple[str, Any]] = [("mesh", m.message(seq, stamp))]
        if self.params.cloud:
            c = self.volume.extract_point_cloud()
            out.append(
                (
                    "cloud",
                    PointCloud(
                        seq=seq, stamp=stamp, points=c.points, colors=c.colors, normals=c.normals
                    ),
                )
            )
        self.mesh_s += time.perf_counter() - t0
        self.meshes_emitted += 1
        self.vertices, self.triangles = len(m.vertices), len(m.triangles)
        self._since_mesh = 0
        self._last_mesh_time = time.monotonic()
        return out

    def summary(self) -> dict[str, Any]:
        n = self.volume.frames_integrated
        return {
            "frames_integrated": n,
            "frames_skipped": self.frames_skipped,
            "meshes_emitted": self.meshes_emitted,
            "mesh_vertices": self.vertices,
            "mesh_triangles": self.triangles,
            "active_blocks": self.volume.active_blocks,
            "voxel_memory_mb": self.volume.memory_bytes / 1e6,
            "integrate_ms_mean": 1000 * self.integrate_s / n if n else None,
            "mesh_ms_mean": 1000 * self.mesh_s / self.meshes_emitted
            if self.meshes_emitted
            else None,
        }
