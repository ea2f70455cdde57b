"""Rerun viewer: frames, camera frustum, trajectories, ground truth and mesh on one timeline."""

from __future__ import annotations

import importlib.abc
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import Mesh, Pose, RGBDFrame
from rvdslam.runtime.messages import Status
from rvdslam.runtime.node import Emitted, Params, Sink

# Entity paths: the 3D scene lives under `world` (the map frame, optical: x right, y down,
# z forward), the 2D inputs before filtering under `input`, time series under `plots`, the
# status table (the thesis's main window) at `status`.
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
STATUS = "status"
# trajectory line widths: negative radii are UI points (rr.Radius.ui_points); the ground
# truth is wider, so it still shows around an estimate that follows it closely
LINE, GT_LINE = -2.0, -3.5
TRACKING = "plots/tracking"
# telemetry figures plotted per node, as `plots/<key>/<node>`: (status key, legend suffix)
NODE_SERIES = {"rate_hz": "", "queue": " queue", "drops": " drops", "latency_ms": ""}
# Saving, Rerun's batcher flushes every 2 s instead of 0.2: its memory grows with the number
# of chunks written (and it takes more when it closes the file). The viewer node alone, fed at
# 15 Hz as in the main job, 750 frames: +7.3 MB while logging and +2.4 MB at the close against
# +12.8 and +21.8 with the default, a file of 31.8 MB against 37.1
SAVE_FLUSH_TICK_S = 2.0
# Rerun keeps every batch logged from Python alive until the next flush (its bindings' "garbage
# queue", drained only by flush and disconnect, so that no release callback takes the GIL at
# the wrong time): a stream that is never flushed holds every image logged to the end. The
# viewer starts a flush, without waiting, every `flush_every_s`. The node fed as in the main
# job (2,700 frames with poses and statuses, an image pair every 15th, as fast as it takes
# them): the process grew by 83 MB from the 300th frame to the 2,400th without, by 16 MB to
# the 1,200th and 21 to the 2,400th with it (what mimalloc, Rerun's allocator, keeps for reuse).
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
    max_image_hz: float = Field(
        10.0, ge=0, description="log images at most this often, wall clock; 0: no limit [Hz]"
    )
    frustum_m: float = Field(0.1, gt=0, description="depth of the drawn camera frustum [m]")
    axis_m: float = Field(0.1, gt=0, description="length of the drawn pose axes [m]")
    trajectory_chunk: int = Field(
        100, ge=2, description="points per logged piece of a trajectory (see Strip) [poses]"
    )
    application_id: str = Field("rvdslam", description="Rerun application id [-]")
    flush_every_s: float = Field(
        SAVE_FLUSH_TICK_S,
        gt=0,
        description="start a flush this often, which frees what Rerun holds of the data [s]",
    )


class Strip:
    """A trajectory logged piece by piece, so a pose costs O(`chunk`), not O(trajectory).

    Re-logging the whole strip with each pose was quadratic over a run. Here each piece is
    its own child entity (`path/0`, `path/1`, ...) holding at most `chunk` points: a new pose
    re-logs only the open piece, and a full piece stays as it was while the next one starts
    at its last point, so the line is unbroken and, scrubbing back, shows the path so far.
    """

    def __init__(self, path: str, chunk: int, color: list[int], radius: float) -> None:
        self.path, self.chunk, self.color, self.radius = path, chunk, color, radius
        self.points: list[np.ndarray] = []
        self.piece = 0

    def add(self, rec: Any, rr: Any, point: np.ndarray) -> None:
        """Append `point` and log the open piece."""
        self.points.append(np.asarray(point, dtype=float).copy())
        strip = rr.LineStrips3D([np.array(self.points)], colors=[self.color], radii=self.radius)
        rec.log(f"{self.path}/{self.piece}", strip)
        if len(self.points) >= self.chunk:
            self.piece += 1
            self.points = [self.points[-1]]

    def clear(self) -> None:
        """Start again at piece 0 (the caller clears the entities)."""
        self.points, self.piece = [], 0


class RerunViewer(Sink):
    """Rerun view of a run: images, camera frustum, trajectory, ground truth, mesh, status.

    Every input is optional. Frames give the colour and depth images (after filtering, and
    before when the frame still carries `raw_color` / `raw_depth`) and the pinhole; poses move
    the camera and extend the trajectory (and the ground truth when they carry it); the latest
    mesh replaces the previous one; status messages (`@telemetry`) become the status table
    and per-node plots of rate, queue, drops and latency.
    Everything is on the `frame` (sequence) and `stamp` (seconds) timelines; a status,
    stamped with the wall clock, is logged at the newest frame seen so far, so the plots and
    the status table line up with the images (Rerun's own `log_time` keeps the wall clock).
    """

    Params = RerunViewerParams
    inputs = {"frames": RGBDFrame, "poses": Pose, "mesh": Mesh, "status": Status}
    required_inputs = ()

    def setup(self) -> None:
        without_pandas_in_pyarrow()
        import rerun as rr

        self.rr = rr
        self.counts = {"frames": 0, "images": 0, "poses": 0, "gt_poses": 0, "meshes": 0}
        chunk = self.params.trajectory_chunk
        self.trajectory = Strip(TRAJECTORY, chunk, [255, 140, 0], LINE)
        self.gt_trajectory = Strip(GT_TRAJECTORY, chunk, [0, 200, 80], GT_LINE)
        self.last_gt_seq: int | None = None
        self._last_image = -float("inf")
        self._pinhole: tuple[Any, ...] | None = None  # the intrinsics last logged
        self._last_flush = time.monotonic()
        self.now: tuple[int, float] = (0, 0.0)  # (seq, stamp) of the newest data message
        self.statuses: dict[str, dict[str, Any]] = {}  # node -> latest status, in arrival order
        self.viewer: subprocess.Popen[bytes] | None = None
        self.url = ""
        self._rec: Any = None  # opened on the first message: constructing a node opens nothing

    @property
    def rec(self) -> Any:
        """The recording stream, connected to its sink (file, viewer or server) on first use."""
        if self._rec is None:
            rr = self.rr
            batching = None  # Rerun's default: a chunk per entity about every 0.2 s
            if self.params.mode == "save":  # nobody watches live: fewer, larger chunks
                batching = rr.ChunkBatcherConfig(flush_tick=SAVE_FLUSH_TICK_S)
            self._rec = rr.RecordingStream(self.params.application_id, batcher_config=batching)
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
            remote = f"rerun+http://{socket.gethostname()}:{p.port}/proxy"
            self.ctx.log.info(
                "%s: serving the recording at %s; from another machine: `rerun %s` (the "
                "server stops with the run)",
                self.ctx.name,
                self.url,
                remote,
            )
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

    def _time(self, seq: int, stamp: float) -> None:
        self.rec.set_time("frame", sequence=seq)
        self.rec.set_time("stamp", duration=stamp)

    # --- inputs ----------------------------------------------------------------------------
    def process(self, port: str, msg: Any) -> Emitted:
        if port == "status":  # wall-clock stamped: shown at the newest data time instead
            self._time(*self.now)
        else:
            self.now = max(self.now, (int(msg.seq), float(msg.stamp)))
            self._time(int(msg.seq), float(msg.stamp))
        if port == "frames":
            self._frame(msg)
        elif port == "poses":
            self._pose(msg)
        elif port == "mesh":
            self._mesh(msg)
        elif port == "status":
            self._status(msg)
        self._flush_now_and_then()
        return None

    def _flush_now_and_then(self) -> None:
        """Start a flush every `flush_every_s`, without waiting for it: it drains Rerun's
        garbage queue (see the note above the params), so the logged data is not held to the end."""
        now = time.monotonic()
        if now - self._last_flush < self.params.flush_every_s:
            return
        self._last_flush = now
        try:
            self.rec.flush(timeout_sec=0.0)
        except RuntimeError as exc:  # a viewer gone: `_flush` says so at the end
            if self.params.mode == "save":
                raise
            self.ctx.log.debug("%s: flush failed: %s", self.ctx.name, exc)

    def _frame(self, f: RGBDFrame) -> None:
        rr, p = self.rr, self.params
        self.counts["frames"] += 1
        # the frustum only when the intrinsics change, static (the viewer shows it at any
        # time, and its memory limit never drops it): a Pinhole cost 0.63 ms to log, a
        # quarter of the node's time a frame
        pinhole = (f.fx, f.fy, f.cx, f.cy, f.width, f.height)
        if pinhole != self._pinhole:
            self._pinhole = pinhole
            self.rec.log(
                IMAGE,
                rr.Pinhole(
                    image_from_camera=f.K,
                    resolution=[f.width, f.height],
                    image_plane_distance=p.frustum_m,
                ),
                static=True,
            )
        if f.gt_pose is not None:
            self._gt(f.seq, f.gt_pose)
        if not p.images or (self.counts["frames"] - 1) % p.image_every:
            return
        now = time.monotonic()  # images are what costs: a person needs no more than ~10 Hz
        if p.max_image_hz and now - self._last_image < 1.0 / p.max_image_hz:
            return
        self._last_image = now
        self.counts["images"] += 1
        self.rec.log(f"{IMAGE}/depth", rr.DepthImage(f.depth, meter=f.depth_scale))
        if f.color is not None:
            self.rec.log(f"{IMAGE}/color", self._color(f.color))
        if f.raw_depth is not None:
            self.rec.log(f"{RAW}/depth", rr.DepthImage(f.raw_depth, meter=f.depth_scale))
        if f.raw_color is not None:
            self.rec.log(f"{RAW}/color", self._color(f.raw_color))

    def _color(self, rgb: np.ndarray) -> Any:
        """The colour image, JPEG-encoded by OpenCV when asked: Rerun's own `compress` goes
        through PIL and an Arrow-to-numpy conversion that imports pandas (43 MB)."""
        q = self.params.jpeg_quality
        if not q:
            return self.rr.Image(rgb)
        import cv2

        bgr = np.ascontiguousarray(rgb[..., ::-1])
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
        if not ok:  # pragma: no cover - OpenCV encodes any HxWx3 uint8 image
            return self.rr.Image(rgb)
        return self.rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg")

    def _pose(self, m: Pose) -> None:
        rr = self.rr
        self.counts["poses"] += 1
        T = np.asarray(m.T, dtype=float)
        self.rec.log(
            CAMERA,
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.TransformAxes3D(self.params.axis_m),
        )
        self.trajectory.add(self.rec, rr, T[:3, 3])
        self.rec.log(f"{TRACKING}/ok", rr.Scalars(float(m.tracking_ok)))
        if np.isfinite(m.quality):
            self.rec.log(f"{TRACKING}/quality", rr.Scalars(float(m.quality)))
        if m.gt_pose is not None:
            self._gt(m.seq, m.gt_pose)

    def _gt(self, seq: int, T_gt: np.ndarray) -> None:
        """Ground truth arrives with frames and poses alike, interleaved: log each sequence
        number once, in order (a reset starts the count again)."""
        if self.last_gt_seq is not None and seq <= self.last_gt_seq:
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
        self.gt_trajectory.add(self.rec, rr, T[:3, 3])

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
        """Per-node plots, and the status table the thesis's main window showed."""
        rr = self.rr
        if s.node not in self.statuses:  # name the node's series once, for the legends
            for key, suffix in NODE_SERIES.items():
                path = f"{PLOTS}/{key}/{s.node}"
                self.rec.log(path, rr.SeriesLines(names=s.node + suffix), static=True)
        self.statuses[s.node] = {"node": s.node, "state": s.state, **s.values}
        for key in NODE_SERIES:
            value = s.values.get(key)
            if isinstance(value, int | float) and not isinstance(value, bool):
                self.rec.log(f"{PLOTS}/{key}/{s.node}", rr.Scalars(float(value)))
        self.rec.log(
            STATUS, rr.TextDocument(status_table(self.statuses), media_type="text/markdown")
        )

    def reset(self) -> None:
        """Forget the trajectories and the mesh; the recording itself goes on."""
        self.trajectory.clear()
        self.gt_trajectory.clear()
        self.last_gt_seq = None
        self.now = (0, 0.0)
        if self._rec is None:
            return
        for path in (TRAJECTORY, GT_TRAJECTORY):  # every piece
            self.rec.log(path, self.rr.Clear(recursive=True))
        self.rec.log(MESH, self.rr.Clear(recursive=False))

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


def status_table(statuses: dict[str, dict[str, Any]]) -> str:
    """The nodes' latest statuses as a markdown table, one row per node in arrival order
    (the telemetry publishes in graph order, so sources come first, as in the thesis);
    the columns are `rvdslam status`'s (imported here: the telemetry module loads Zenoh and
    rich's live display, which `rvdslam check` and `nodes` need not)."""
    from rvdslam.runtime.telemetry import COLUMNS, cell

    def md(text: str) -> str:
        return text.replace("|", "/").replace("\n", " ")[:60]

    rows = ["| " + " | ".join(h for h, _, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for s in statuses.values():
        rows.append("| " + " | ".join(md(cell(s, k, f)) for _, k, f in COLUMNS) + " |")
    return "\n".join(rows)


class _NoPandas(importlib.abc.MetaPathFinder):
    """An import hook that refuses pandas, while pyarrow asks whether it is there."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name == "pandas":
            raise ImportError("pandas is not needed to log to Rerun")


def without_pandas_in_pyarrow() -> None:
    """Keep pyarrow from importing pandas by itself (43 MB of RSS in the main job, measured).

    pyarrow's `pa.array` asks whether a numpy array is a pandas categorical and imports pandas
    to answer when it is installed (here for evo, a test dependency); Rerun converts every
    logged batch with it. pyarrow asks once per process and remembers the answer, so it is
    asked here while pandas cannot be imported. Nothing else changes: pandas still imports
    normally afterwards, and pyarrow's own pandas conversions (`to_pandas`) still work.
    """
    if "pandas" in sys.modules:
        return  # already paid for
    import pyarrow as pa

    hook = _NoPandas()
    sys.meta_path.insert(0, hook)
    try:
        pa.array(np.zeros(1))
    finally:
        sys.meta_path.remove(hook)


def blueprint() -> Any:
    """The thesis's two windows side by side. Left, the visualisation window: the 3D scene
    with the camera frustum and axes, the origin, both trajectories and the mesh. Right, the
    main window: the nodes' status table over the images before and after filtering, over
    the time series (rates, queues and drops, latency, tracking) in tabs."""
    import rerun.blueprint as rrb

    def plot(name: str, *keys: str) -> Any:
        return rrb.TimeSeriesView(
            name=name, origin=PLOTS, contents=[f"{PLOTS}/{k}/**" for k in keys]
        )

    return rrb.Blueprint(
        rrb.Horizontal(
            # the depth image would also show here, as a point cloud over the mesh: left out
            rrb.Spatial3DView(
                name="scene", origin=WORLD, contents=["$origin/**", f"- {IMAGE}/depth"]
            ),
            rrb.Vertical(
                rrb.TextDocumentView(name="status", origin=STATUS),
                rrb.Grid(
                    rrb.Spatial2DView(name="colour (raw)", origin=f"{RAW}/color"),
                    rrb.Spatial2DView(name="depth (raw)", origin=f"{RAW}/depth"),
                    rrb.Spatial2DView(name="colour", origin=IMAGE, contents=f"{IMAGE}/color"),
                    rrb.Spatial2DView(name="depth", origin=IMAGE, contents=f"{IMAGE}/depth"),
                    grid_columns=2,
                ),
                rrb.Tabs(
                    plot("rates", "rate_hz"),
                    plot("queues and drops", "queue", "drops"),
                    plot("latency", "latency_ms"),
                    plot("tracking", "tracking"),
                ),
                row_shares=[1.5, 3, 1.4],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame", play_state="following", state="collapsed"),
        collapse_panels=True,
    )
