"""Rerun viewer: frames, camera frustum, trajectories, ground truth and mesh on one timeline."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from rvdslam.runtime.messages import Mesh, Pose, RGBDFrame, Status
from rvdslam.runtime.node import Emitted, Params, Sink

# Entity paths: the 3D scene lives under `world` (the map frame, optical: x right, y down,
# z forward), the 2D inputs before filtering under `input`, time series under `plots`.
WORLD = "world"
CAMERA = "world/camera"
IMAGE = "world/camera/image"  # the pinhole: a frustum in 3D, the filtered images under it
TRAJECTORY = "world/trajectory"
GT_CAMERA = "world/ground_truth"
GT_TRAJECTORY = "world/ground_truth_trajectory"
MESH = "world/mesh"
ORIGIN = "world/origin"
RAW = "input"
PLOTS = "plots"

# Rerun 0.41 keeps analytics off when its config says so (`rerun analytics disable`) or when
# `CI` is set; the spawned viewer gets the latter in its own environment only.
VIEWER_ENV = {"CI": "1", "RERUN_APP_ONLY": "true"}


class RerunViewerParams(Params):
    mode: Literal["save", "spawn", "serve"] = Field(
        "save", description="save an .rrd file, spawn a local viewer, or serve over gRPC [-]"
    )
    path: str = Field("viewer.rrd", description="recording file in save mode [path]")
    port: int = Field(
        9876, ge=1, le=65535, description="viewer port (spawn) or gRPC port (serve) [-]"
    )
    headless: bool = Field(
        False, description="spawn the viewer without a window (needs a GPU context) [-]"
    )
    images: bool = Field(True, description="log colour and depth images [-]")
    jpeg_quality: int = Field(
        0, ge=0, le=100, description="JPEG-compress colour images at this quality; 0 = raw [-]"
    )
    image_every: int = Field(1, ge=1, description="log the images of every n-th frame [frames]")
    frustum_m: float = Field(0.1, gt=0, description="depth of the drawn camera frustum [m]")
    axis_m: float = Field(0.1, gt=0, description="length of the drawn pose axes [m]")
    application_id: str = Field("rvdslam", description="Rerun application id [-]")


class RerunViewer(Sink):
    """Rerun view of a run: images, camera frustum, trajectory, ground truth, mesh, status.

    Every input is optional. Frames give the colour and depth images (after filtering, and
    before when the frame still carries `raw_color` / `raw_depth`) and the pinhole; poses move
    the camera and extend the trajectory (and the ground truth when they carry it); the latest
    mesh replaces the previous one; status messages become per-node rate and drop plots.
    Everything is on the `frame` (sequence) and `stamp` (seconds) timelines.
    """

    Params = RerunViewerParams
    inputs = {"frames": RGBDFrame, "poses": Pose, "mesh": Mesh, "status": Status}
    required_inputs = ()

    def setup(self) -> None:
        import rerun as rr

        self.rr = rr
        self.counts = {"frames": 0, "images": 0, "poses": 0, "gt_poses": 0, "meshes": 0}
        self.positions: list[np.ndarray] = []
        self.gt_positions: list[np.ndarray] = []
        self.last_gt_seq: int | None = None
        self.viewer: subprocess.Popen[bytes] | None = None
        self.url = ""
        self._rec: Any = None  # opened on the first message: constructing a node opens nothing

    @property
    def rec(self) -> Any:
        """The recording stream, connected to its sink (file, viewer or server) on first use."""
        if self._rec is None:
            rr = self.rr
            self._rec = rr.RecordingStream(self.params.application_id)
            self._connect(blueprint())
            self._rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
            self._rec.log(ORIGIN, rr.TransformAxes3D(self.params.axis_m), static=True)
        return self._rec

    def _connect(self, bp: Any) -> None:
        p = self.params
        if p.mode == "save":
            out = self.ctx.path(p.path)
            out.parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(out, default_blueprint=bp)
            self.url = str(out)
        elif p.mode == "serve":
            self.url = self._rec.serve_grpc(grpc_port=p.port, default_blueprint=bp)
        else:  # spawn: our own process, so the viewer's environment is ours to set
            exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"
            args = [exe, "--port", str(p.port), "--hide-welcome-screen"]
            self.viewer = subprocess.Popen(
                args + ["--headless"] if p.headless else args,
                env={**os.environ, **VIEWER_ENV},
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            self.url = f"rerun+http://127.0.0.1:{p.port}/proxy"
            self._rec.connect_grpc(self.url, default_blueprint=bp)

    def _time(self, msg: Any) -> None:
        self.rec.set_time("frame", sequence=int(msg.seq))
        self.rec.set_time("stamp", duration=float(msg.stamp))

    # --- inputs ----------------------------------------------------------------------------
    def process(self, port: str, msg: Any) -> Emitted:
        self._time(msg)
        if port == "frames":
            self._frame(msg)
        elif port == "poses":
            self._pose(msg)
        elif port == "mesh":
            self._mesh(msg)
        elif port == "status":
            self._status(msg)
        return None

    def _frame(self, f: RGBDFrame) -> None:
        rr, p = self.rr, self.params
        self.counts["frames"] += 1
        self.rec.log(
            IMAGE,
            rr.Pinhole(
                image_from_camera=f.K,
                resolution=[f.width, f.height],
                image_plane_distance=p.frustum_m,
            ),
        )
        if f.gt_pose is not None:
            self._gt(f.seq, f.gt_pose)
        if not p.images or (self.counts["frames"] - 1) % p.image_every:
            return
        self.counts["images"] += 1
        self.rec.log(f"{IMAGE}/depth", rr.DepthImage(f.depth, meter=f.depth_scale))
        if f.color is not None:
            self.rec.log(f"{IMAGE}/color", self._color(f.color))
        if f.raw_depth is not None:
            self.rec.log(f"{RAW}/depth", rr.DepthImage(f.raw_depth, meter=f.depth_scale))
        if f.raw_color is not None:
            self.rec.log(f"{RAW}/color", self._color(f.raw_color))

    def _color(self, rgb: np.ndarray) -> Any:
        image = self.rr.Image(rgb)
        q = self.params.jpeg_quality
        return image.compress(jpeg_quality=q) if q else image

    def _pose(self, m: Pose) -> None:
        rr = self.rr
        self.counts["poses"] += 1
        T = np.asarray(m.T, dtype=float)
        self.rec.log(
            CAMERA,
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.TransformAxes3D(self.params.axis_m),
        )
        self.positions.append(T[:3, 3].copy())
        self.rec.log(TRAJECTORY, rr.LineStrips3D([np.array(self.positions)], colors=[255, 140, 0]))
        self.rec.log(f"{PLOTS}/tracking_ok", rr.Scalars(float(m.tracking_ok)))
        if np.isfinite(m.quality):
            self.rec.log(f"{PLOTS}/quality", rr.Scalars(float(m.quality)))
        if m.gt_pose is not None:
            self._gt(m.seq, m.gt_pose)

    def _gt(self, seq: int, T_gt: np.ndarray) -> None:
        """Ground truth arrives with frames and poses alike: log each sequence number once."""
        if self.last_gt_seq == seq:
            return
        rr = self.rr
        self.last_gt_seq = seq
        self.counts["gt_poses"] += 1
        T = np.asarray(T_gt, dtype=float)
        self.rec.log(
            GT_CAMERA,
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.TransformAxes3D(self.params.axis_m),
        )
        self.gt_positions.append(T[:3, 3].copy())
        strip = np.array(self.gt_positions)
        self.rec.log(GT_TRAJECTORY, rr.LineStrips3D([strip], colors=[0, 200, 80]))

    def _mesh(self, m: Mesh) -> None:
        rr = self.rr
        self.counts["meshes"] += 1
        colors = None
        if m.colors is not None:
            colors = np.clip(np.asarray(m.colors) * 255.0, 0, 255).astype(np.uint8)
        self.rec.log(
            MESH,
            rr.Mesh3D(
                vertex_positions=np.asarray(m.vertices, dtype=np.float32),
                triangle_indices=np.asarray(m.triangles, dtype=np.uint32),
                vertex_colors=colors,
                vertex_normals=None if m.normals is None else np.asarray(m.normals, np.float32),
            ),
        )

    def _status(self, s: Status) -> None:
        for key in ("rate_hz", "drops", "queue"):
            value = s.values.get(key)
            if isinstance(value, int | float):
                self.rec.log(f"{PLOTS}/nodes/{s.node}/{key}", self.rr.Scalars(float(value)))

    def reset(self) -> None:
        """Forget the trajectories and the mesh; the recording itself goes on."""
        self.positions.clear()
        self.gt_positions.clear()
        self.last_gt_seq = None
        if self._rec is None:
            return
        for path in (TRAJECTORY, GT_TRAJECTORY, MESH):
            self.rec.log(path, self.rr.Clear(recursive=False))

    # --- end ---------------------------------------------------------------------------------
    def _flush(self) -> None:
        """Flush; a viewer that went away (closed window, no display) is a warning, not an
        error, so the pipeline it watches is not brought down by it."""
        if self.viewer is not None and self.viewer.poll() is not None:
            self.ctx.log.warning(
                "%s: the spawned rerun viewer exited (code %s): nothing more is shown",
                self.ctx.name,
                self.viewer.returncode,
            )
            return
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:
            if self.params.mode == "save":
                raise
            self.ctx.log.warning("%s: rerun viewer not reachable: %s", self.ctx.name, exc)

    def finish(self) -> Emitted:
        self._flush()
        return None

    def close(self) -> None:
        if self._rec is None:
            return
        self._flush()
        self._rec.disconnect()  # closes the file (with its footer) or the connection

    def summary(self) -> dict[str, Any]:
        return {"mode": self.params.mode, "target": self.url, **self.counts}


def blueprint() -> Any:
    """The thesis's two windows side by side: the 3D scene, and images over time series."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="scene", origin=WORLD),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(name="colour", origin=IMAGE, contents=f"{IMAGE}/color"),
                    rrb.Spatial2DView(name="depth", origin=IMAGE, contents=f"{IMAGE}/depth"),
                ),
                rrb.Horizontal(
                    rrb.Spatial2DView(name="colour (raw)", origin=f"{RAW}/color"),
                    rrb.Spatial2DView(name="depth (raw)", origin=f"{RAW}/depth"),
                ),
                rrb.TimeSeriesView(name="status", origin=PLOTS),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
