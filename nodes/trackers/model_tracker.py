"""Frame-to-model tracking (KinectFusion, thesis 2.3): align each frame to the fused TSDF model.

Per frame: predict the pose (constant velocity, or the last pose), raycast the model's depth
from there, align the frame to that synthetic view, then fuse the frame at the aligned pose.
The model averages many frames, so tracking against it drifts much less than against the
previous, noisy frame. Two aligners, chosen by `method`:

- `icp`: projective point-to-plane ICP, coarse to fine, one Open3D kernel call per iteration
  (`t.pipelines.odometry.compute_odometry_result_point_to_plane`), the frame as source and
  the model view as target. The target's vertex and normal maps come from the raycast depth,
  smoothed a little: Open3D's ray caster reads the nearest voxel, so its depth is a fine
  staircase and its normals rough, and `rgbd_odometry_multi_scale` on the raw raycast (as
  Open3D's own SLAM does) lost half its normals to holes and biased the alignment by mm;
- `difodo`: our DIFODO (range flow, coarse to fine) with the raycast depth as the previous
  frame: both images share the predicted view, so DIFODO estimates the small correction;
- `odometry`: Open3D's `rgbd_odometry_multi_scale`, the call Open3D's dense SLAM tracks with
  (`Model.track_frame_to_model`), frame onto the raw raycast, PointToPlane or Hybrid (depth
  and colour: the model's colour is fused and ray cast by Open3D, which costs).

Only the bounding box of the frame's valid depth is raycast, aligned and fused (a
box-filtered frame is mostly empty), in sizes that are multiples of 8, which Open3D's ray
caster needs. Two knobs trade work for nothing measurable (AUTO_SETTINGS, by image width):
`downsample` raycasts and aligns at every n-th pixel (the frame subsampled the same way), and
`integrate_every` fuses every n-th tracked frame (the others are tracked against the model,
not fused into it). No photometric term yet: depth only. `summary()` has the CPU time of
raycast, alignment and integration per frame.

The TSDF work (integration, raycasting, meshing) is `rvdslam.nodes.lib.tsdf_volume.TsdfVolume`, the
same code as the `tsdf` mapper node, so this one node serves as tracker and mapper.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal, NamedTuple

import numpy as np
from pydantic import Field, model_validator

from rvdslam.nodes.lib import camera
from rvdslam.nodes.lib.messages import Mesh, Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.lib.serial import open3d_serial
from rvdslam.nodes.lib.tsdf_params import VolumeParams
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams
from rvdslam.nodes.trackers.difodo import Difodo
from rvdslam.runtime.node import Emitted

if TYPE_CHECKING:
    from rvdslam.nodes.lib.tsdf_volume import Intrinsics, Raycast

RAYCAST_STEP = 8  # Open3D's ray caster needs image sizes in multiples of this [px]


class _Auto(NamedTuple):
    """Settings in force for one image width ('auto' resolved)."""

    downsample: int
    integrate_every: int


# (smallest image width, settings), widest first. Measured on redkitchen-50 (640x480, 50
# frames, 5 mm voxels, 8^3 blocks; rates per CPU second at load average 13-16 on 2 cores, so
# low bounds), downsample / integrate_every, with Open3D's kernels: difodo 1/1 ATE 5.54 mm at
# 2.9 Hz (raycast 197 ms, align 44, integrate 105 per frame), 2/1 5.50 mm at 5.2 Hz, 4/1 5.46
# mm at 6.9 Hz, 4/2 5.51 mm at 9.5 Hz, 2/2 5.74, 2/3 5.95, 2/4 6.05 mm; icp 1/1 7.35 mm at 2.8
# Hz, 4/1 7.45, 4/2 6.50 mm, 2/3 6.35 mm. With ours (`tsdf_raycast`): difodo 4/1 5.52 mm at
# 9.0 Hz, 4/2 5.56 at 13.2, 4/3 5.51 at 15.8, 4/4 5.71 at 17.6; icp 4/2 6.72 at 11.6, 4/3 6.62
# at 14.9, 4/4 6.78 at 13.8. Tracking at 160x120 costs nothing there, fusing every 3rd frame
# nothing either (integration, 80-95 ms a frame whatever the block size, dominates).
# The scenario (512x424, box-filtered) keeps every pixel and every frame, as it was measured.
AUTO_SETTINGS: tuple[tuple[int, _Auto], ...] = (
    (600, _Auto(4, 3)),
    (0, _Auto(1, 1)),
)


@dataclass
class _Window:
    """The part of a frame that is tracked and fused: rows v0:v1, columns u0:u1, with the
    intrinsics of the crop (principal point shifted) and the frame's valid depth count."""

    v0: int
    v1: int
    u0: int
    u1: int
    intrinsics: Intrinsics
    valid: int = 0
    scale: int = 1  # raycast and align at every `scale`-th pixel of the window

    @property
    def track_intrinsics(self) -> Intrinsics:
        """Intrinsics of the window subsampled by `scale`: pixel (v, u) sits on (s v, s u)."""
        s = self.scale
        fx, fy, cx, cy = self.intrinsics
        return fx / s, fy / s, cx / s, cy / s

    @property
    def width(self) -> int:
        return self.u1 - self.u0

    @property
    def height(self) -> int:
        return self.v1 - self.v0

    def crop(self, image: np.ndarray) -> np.ndarray:
        return image[self.v0 : self.v1, self.u0 : self.u1]

    def track(self, image: np.ndarray) -> np.ndarray:
        """The window at the tracking resolution (every `scale`-th pixel)."""
        return self.crop(image)[:: self.scale, :: self.scale]


def _span(lo: int, hi: int, margin: int, step: int, size: int) -> tuple[int, int]:
    """[lo, hi) widened by `margin`, its length a multiple of `step`, kept inside [0, size)."""
    lo, hi = max(int(lo) - margin, 0), min(int(hi) + margin, size)
    length = min(-(-(hi - lo) // step) * step, size - size % step)
    lo = min(lo, size - length)
    return lo, lo + length


def _smooth_depth(depth: np.ndarray, max_diff: float) -> np.ndarray:
    """3x3 Gaussian of the valid depth (0 = invalid), NaN where invalid; a pixel whose
    smoothed depth moves by more than `max_diff` (a depth edge) keeps its own."""
    import cv2

    valid = (depth > 0).astype(np.float32)
    num = cv2.GaussianBlur(depth * valid, (3, 3), 0.8, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(valid, (3, 3), 0.8, borderType=cv2.BORDER_CONSTANT)
    smooth = num / np.maximum(den, np.float32(1e-6))
    out = np.where(np.abs(smooth - depth) <= max_diff, smooth, depth)
    out[valid == 0] = np.nan
    return out.astype(np.float32, copy=False)


class ModelTrackerParams(TrackerParams, VolumeParams):
    depth_max: float = Field(
        3.0,
        gt=0,
        le=20.0,
        description="depth beyond which pixels are neither tracked nor fused [m]",
    )
    block_resolution: int = Field(
        8, ge=2, le=32, description="voxels per block edge (8: 4 cm blocks at 5 mm) [voxels]"
    )
    method: Literal["icp", "difodo", "odometry"] = Field(
        "difodo",
        description="aligner: difodo (ours, range flow), icp (projective point-to-plane) or"
        " odometry (Open3D's multi-scale RGB-D odometry, as its dense SLAM tracks)",
    )
    prediction: Literal["constant_velocity", "last_pose"] = Field(
        "constant_velocity", description="pose the model is raycast from for each new frame"
    )
    icp_iterations: list[Annotated[int, Field(ge=1)]] = Field(
        [6, 4, 2], min_length=1, description="icp: iterations per pyramid level, coarsest first"
    )
    depth_diff: float = Field(
        0.03, gt=0, description="icp: depth difference above which a pixel pair is an outlier [m]"
    )
    depth_huber_delta: float = Field(0.02, gt=0, description="icp: Huber threshold on depth [m]")
    # odometry on redkitchen-50 (`bench/model_tracker.py --source kitchen --starts 0 3 6 10
    # 15`, 5 mm voxels, load 3-6): PointToPlane with the auto 4/3 ATE 7.52 mm, x0.68 of Open3D's
    # dense SLAM over the starts (difodo 5.52 mm, x0.89), 21 Hz per CPU second; 2/3 6.60 mm
    # x0.77 at 11 Hz; 1/1 8.08 mm x0.54 at 4.3 Hz; but RPE over 1 s 11.7 mm 0.78 deg and end
    # drift 10.7 mm, better than both (17.2 / 20.5 mm, 21.9 / 31.7 mm). Hybrid 31.5 mm x0.17,
    # its colour ray cast 42 against 20 ms a frame. Not the default: see docs/results.md.
    odometry_method: Literal["PointToPlane", "Hybrid"] = Field(
        "PointToPlane",
        description="odometry: Open3D's residual, depth (PointToPlane) or depth and colour"
        " (Hybrid: needs `color`, the model's colour is ray cast)",
    )
    odometry_iterations: list[Annotated[int, Field(ge=1)]] = Field(
        [6, 3, 1], min_length=1, description="odometry: iterations per level, coarsest first"
    )
    odometry_depth_diff: float = Field(
        0.07, gt=0, description="odometry: depth difference of an outlier pair [m]"
    )
    odometry_huber_delta: float = Field(
        0.05, gt=0, description="odometry: Huber threshold on depth [m]"
    )
    difodo_levels: int = Field(4, ge=1, le=8, description="difodo: coarse-to-fine levels [1]")
    downsample: Annotated[int, Field(ge=1, le=8)] | Literal["auto"] = Field(
        "auto",
        description="raycast and align at every n-th pixel (2: 640x480 -> 320x240), 1-8;"
        " auto: by image width (AUTO_SETTINGS) [px]",
    )
    integrate_every: Annotated[int, Field(ge=1, le=30)] | Literal["auto"] = Field(
        "auto",
        description="fuse every n-th tracked frame into the model, 1-30; auto: by image"
        " width (AUTO_SETTINGS) [frames]",
    )
    raycast_weight: float = Field(
        3.0,
        ge=0,
        description="fused weight a voxel needs to be raycast (min with frames fused) [frames]",
    )
    min_fitness: float = Field(
        0.2,
        ge=0,
        le=1,
        description="icp, odometry: tracking lost when Open3D's fitness is below this",
    )
    min_valid_fraction: float = Field(
        0.01, ge=0, le=1, description="tracking lost when fewer frame (or model) pixels are valid"
    )
    roi: bool = Field(
        True, description="work in the bounding box of the frame's valid depth only (faster)"
    )
    roi_margin_px: int = Field(
        24, ge=0, description="margin around the valid depth's bounding box [px]"
    )
    mesh_every_frames: int = Field(
        0, ge=0, description="emit the model's mesh every N fused frames (0: only at the end)"
    )

    @property
    def hybrid(self) -> bool:
        """Aligning colour too (Open3D's Hybrid): the model fuses and ray casts colour."""
        return self.method == "odometry" and self.odometry_method == "Hybrid"

    @model_validator(mode="after")
    def _hybrid_needs_colour(self) -> ModelTrackerParams:
        if self.hybrid and not self.color:
            raise ValueError(
                "odometry_method Hybrid aligns colour, and `color` is off: set color: true"
                " or use PointToPlane"
            )
        return self


class ModelTracker(Tracker):
    """Frame-to-model tracking against the raycast TSDF model (icp, difodo or Open3D's
    odometry); emits its mesh.

    Quality: `icp` and `odometry` the fraction of the frame's valid pixels with a correspondence in the raycast,
    `difodo` the weighted RMS range-flow residual [m]. A frame with too little depth, a model
    view with too few pixels, a failed or poorly fitting alignment, or a jump the base
    rejects is tracking lost: the pose is held, the frame is not fused and the velocity is
    forgotten, so the next frame is aligned to the model seen from the last good pose. The
    first frame with depth (or the first after `reset`) starts the model at the identity.
    """

    Params = ModelTrackerParams
    inputs = {"frames": RGBDFrame}
    outputs = {"poses": Pose, "frames": PosedFrame, "mesh": Mesh}
    params: ModelTrackerParams

    def setup(self) -> None:
        from open3d.t.pipelines import odometry as _odometry  # Open3D: on build, not on load

        from rvdslam.nodes.lib.tsdf_volume import TsdfVolume

        super().setup()
        p = self.params
        # Colour serves the mesh only (tracking is on depth), so it is fused only if some
        # node reads `mesh`; the default graph's mesh is the key-frame TSDF's. The default
        # graph on redkitchen-50 as `bench/targets.py` runs it (5 mm voxels, auto 4/3): the
        # tracker's CPU a frame 100-101 -> 67-79 ms, integration 74 -> 40-53 ms (two pairs,
        # load 5); at load 15, integration 67-77 of 92-103 ms with colour, 33-34 of 58 without.
        # `bench.model_tracker` runs depth only, so the pipeline's tracker cost more than it.
        colour = p.hybrid or (p.color and self.ctx.is_read("mesh"))
        self.volume = TsdfVolume.from_params(p.model_copy(update={"color": colour}))
        self.velocity = np.eye(4)  # last accepted frame-to-frame motion
        # `odometry`'s settings as Open3D takes them
        self.criteria = [_odometry.OdometryConvergenceCriteria(n) for n in p.odometry_iterations]
        self.loss = _odometry.OdometryLossParams(
            depth_outlier_trunc=p.odometry_depth_diff, depth_huber_delta=p.odometry_huber_delta
        )
        self.residual = getattr(_odometry.Method, p.odometry_method)
        # DIFODO's settings against the model, on redkitchen-50 (5 mm voxels, auto 4/3; ATE,
        # Open3D's dense SLAM 5.45 mm): occlusion slope 0 / 2 / 4 / 8 5.85 / 5.48 / 5.51 /
        # 5.62 mm, levels 3 / 4 / 5 5.58 / 5.51 / 5.82 mm, velocity filter off 5.48, its eigen
        # weight 2 5.55; on debris levels 3 / 5 58.6 / 57.9 mm against 58.2 (one revolution
        # at 10 deg/s). Within 0.4 mm of each other on 50 frames: none is a gain to adopt.
        # Nor over nine sub-sequences of the room (docs/results.md, "Where it loses"): ATE ratio to
        # Open3D's dense SLAM x0.919 as set, 0.914-0.925 with slope 2 / 8, 3 levels or no filter.
        self.difodo = (
            Difodo(
                ctf_levels=p.difodo_levels,
                downsample=1,  # the raycast and the frame come subsampled (`downsample`)
                occlusion_slope=4.0,  # what model_tracker's figures were measured with
                max_depth=p.depth_max,
                max_jump_m=p.max_jump_m,
                max_jump_deg=p.max_jump_deg,
            )
            if p.method == "difodo"
            else None
        )
        self.meshes_emitted = 0
        self.frames_fused = 0
        self._unfused = 0  # frames tracked since the last fused one
        self._since_mesh = 0
        self._last = (0, 0.0)  # seq and stamp of the last fused frame
        self.timing = {"raycast": 0.0, "align": 0.0, "integrate": 0.0}

    # --- tracking ---------------------------------------------------------------------------
    def estimate(self, frame: RGBDFrame) -> Motion:
        """Motion since the last tracked frame, from aligning to the model at the prediction;
        `pending` is the frame's working window, fused in `after_pose` if accepted."""
        p = self.params
        if np.count_nonzero(frame.depth) < max(p.min_valid_fraction * frame.depth.size, 1):
            return Motion(None, quality=0.0)
        window = self._roi(frame)
        if self.volume.frames_integrated == 0:  # first frame: it starts the model
            return Motion(np.eye(4), quality=1.0, pending=window)
        velocity = self.velocity if p.prediction == "constant_velocity" else np.eye(4)
        T_pred = self.T_map_camera @ velocity
        t0 = time.thread_time()  # CPU time: what a shared machine cannot inflate
        # Voxels seen fewer times than `raycast_weight` are not trusted, but the first frames
        # must see something: the threshold grows with the frames fused (as Open3D's SLAM).
        self.volume.weight_threshold = min(float(self.volume.frames_integrated), p.raycast_weight)
        s = window.scale
        view = self.volume.raycast(
            T_pred, window.track_intrinsics, window.width // s, window.height // s, color=p.hybrid
        )
        self.volume.weight_threshold = p.weight_threshold
        t1 = time.thread_time()
        self.timing["raycast"] += t1 - t0
        if np.count_nonzero(view.depth) < max(p.min_valid_fraction * window.valid / s**2, 1):
            return Motion(None, quality=0.0)
        depth = window.track(frame.depth)
        aligners = {"icp": self._icp, "difodo": self._difodo, "odometry": self._rgbd_odometry}
        align = aligners[p.method]
        result = align(depth, frame, view, window)
        self.timing["align"] += time.thread_time() - t1
        if result.T_prev_curr is None:
            return result
        # T_last_curr = T_last_pred @ T_pred_curr
        return result._replace(T_prev_curr=velocity @ result.T_prev_curr, pending=window)

    def _roi(self, frame: RGBDFrame) -> _Window:
        """The bounding box of the frame's valid depth, widened by `roi_margin_px` and to a
        multiple of 8 and of the pyramid step (a box-filtered frame is mostly empty: raycast,
        align and fuse only where the target is)."""
        p = self.params
        valid = frame.depth > 0
        rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
        # Pyramid levels halve the window exactly, and Open3D's ray caster reads its range
        # map at (u // 8, v // 8): a size not a multiple of 8 reads past that map, and rays
        # then march for minutes (seen here: a 240x180 window hung). Multiples of 8 it is.
        levels = {
            "icp": len(p.icp_iterations),
            "odometry": len(p.odometry_iterations),
            "difodo": p.difodo_levels,
        }[p.method]
        scale = self._auto(frame.width).downsample
        step = scale * math.lcm(2 ** (levels - 1), RAYCAST_STEP)
        h, w = frame.depth.shape
        if not p.roi:
            rows, cols, margin = np.array([0, h - 1]), np.array([0, w - 1]), 0
        else:
            margin = p.roi_margin_px
        v0, v1 = _span(rows[0], rows[-1] + 1, margin, step, h)
        u0, u1 = _span(cols[0], cols[-1] + 1, margin, step, w)
        intrinsics = (frame.fx, frame.fy, frame.cx - u0, frame.cy - v0)
        return _Window(v0, v1, u0, u1, intrinsics, int(np.count_nonzero(valid)), scale)

    def _auto(self, width: int) -> _Auto:
        """The params with every 'auto' replaced by the AUTO_SETTINGS row for this width."""
        p = self.params
        auto = next(row for min_width, row in AUTO_SETTINGS if width >= min_width)
        return _Auto(
            auto.downsample if p.downsample == "auto" else p.downsample,
            auto.integrate_every if p.integrate_every == "auto" else p.integrate_every,
        )

    def _icp(self, depth: np.ndarray, frame: RGBDFrame, view: Raycast, window: _Window) -> Motion:
        """T_pred_curr by projective point-to-plane ICP of the frame (source) onto the raycast
        (target: vertex and normal maps of the smoothed model depth), coarse to fine."""
        import open3d.core as o3c
        from open3d.t.pipelines import odometry as _odometry

        p = self.params
        z = depth.astype(np.float32) * np.float32(1.0 / frame.depth_scale)
        z[(z <= 0) | (z > p.depth_max)] = np.nan
        # Open3D's ray caster reads the nearest voxel, so its depth is a fine staircase along
        # the voxel grid; its TSDF-gradient normals are as rough. Smoothing the depth a little
        # (depth-aware) and taking normals from the smoothed surface removed most of the bias
        # this left in the alignment (measured on the scenario: see the tests).
        model = _smooth_depth(view.depth, p.depth_diff)
        fx, fy, cx, cy = window.track_intrinsics
        T = o3c.Tensor(np.eye(4))
        levels = len(p.icp_iterations)
        result = None
        try:
            for level, iterations in enumerate(p.icp_iterations):
                s = 2 ** (levels - 1 - level)  # coarse pixel (v, u) sits on fine (s v, s u)
                K = np.array([[fx / s, 0, cx / s], [0, fy / s, cy / s], [0, 0, 1.0]])
                source = o3c.Tensor(camera.vertex_map(z[::s, ::s], K))
                tv = camera.vertex_map(model[::s, ::s], K)
                tn = o3c.Tensor(camera.normal_map(tv))
                tv = o3c.Tensor(tv)
                Kt = o3c.Tensor(K)
                previous = (0.0, 1.0)
                for _ in range(iterations):
                    result = _odometry.compute_odometry_result_point_to_plane(
                        source, tv, tn, Kt, T, p.depth_diff, p.depth_huber_delta
                    )
                    T = result.transformation @ T
                    now = (float(result.inlier_rmse), float(result.fitness))
                    if abs(now[1] - previous[1]) < 1e-6 * previous[1] and abs(
                        now[0] - previous[0]
                    ) < 1e-6 * max(previous[0], 1e-12):
                        break
                    previous = now
        except RuntimeError:  # degenerate system (too few correspondences)
            return Motion(None, quality=0.0)
        # Open3D divides the inliers by every pixel of the image: count valid ones instead
        fitness = float(result.fitness) * z.size / max(np.count_nonzero(depth), 1)
        if fitness < p.min_fitness:
            return Motion(None, quality=fitness)
        return Motion(T.numpy(), quality=fitness)

    def _rgbd_odometry(
        self, depth: np.ndarray, frame: RGBDFrame, view: Raycast, window: _Window
    ) -> Motion:
        """T_pred_curr by Open3D's `rgbd_odometry_multi_scale` of the frame (source) onto the
        ray cast (target), from the identity: the library call Open3D's dense SLAM tracks
        with (`Model.track_frame_to_model`), on our model's view."""
        import open3d as o3d
        import open3d.core as o3c
        from open3d.t.pipelines import odometry as _odometry

        p = self.params
        z = depth.astype(np.float32) * np.float32(1.0 / frame.depth_scale)
        if p.hybrid:
            if frame.color is None or frame.color.shape[:2] != frame.depth.shape:
                raise ValueError(
                    f"{self.ctx.name}: odometry_method Hybrid needs colour frames of the depth's"
                    " size; this frame has none or another size (use PointToPlane)"
                )
            colour = window.track(frame.color).astype(np.float32) * np.float32(1 / 255)
            model_colour = view.color
        else:  # PointToPlane reads no colour, but an RGBDImage has one
            colour = model_colour = np.zeros((*z.shape, 3), np.float32)
        source = o3d.t.geometry.RGBDImage(
            o3d.t.geometry.Image(np.ascontiguousarray(colour)), o3d.t.geometry.Image(z)
        )
        target = o3d.t.geometry.RGBDImage(
            o3d.t.geometry.Image(np.ascontiguousarray(model_colour)),
            o3d.t.geometry.Image(np.ascontiguousarray(view.depth)),
        )
        fx, fy, cx, cy = window.track_intrinsics
        K = o3c.Tensor(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]))
        try:
            result = _odometry.rgbd_odometry_multi_scale(
                source,
                target,
                K,
                o3c.Tensor(np.eye(4)),
                1.0,
                p.depth_max,
                self.criteria,
                self.residual,
                self.loss,
            )
        except RuntimeError:  # degenerate system (too few correspondences)
            return Motion(None, quality=0.0)
        # Open3D divides the inliers by every pixel of the image: count valid ones instead
        fitness = float(result.fitness) * z.size / max(np.count_nonzero(depth), 1)
        if fitness < p.min_fitness:
            return Motion(None, quality=fitness)
        return Motion(result.transformation.numpy(), quality=fitness)

    def _difodo(
        self, depth: np.ndarray, frame: RGBDFrame, view: Raycast, window: _Window
    ) -> Motion:
        """T_pred_curr by DIFODO with the raycast (in metres) as the previous depth image."""
        fx, fy, cx, cy = window.track_intrinsics
        k = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
        # The raycast is at the prediction: the expected correction is zero (the default
        # prior), so DIFODO's velocity filter leans poorly constrained directions towards it.
        # The base's degeneracy test reads DIFODO's normal matrix, which flags no frame of a
        # revolution at 10 deg/s on any library target but the first (an identity): the view's
        # point-to-plane information (the other trackers') flags the stage's side views
        # too (2.8-3.4e-3 < 3e-3, 267 of 540 frames), and the constant-spin model carried
        # there made the stage's ATE 103.7 mm against 26.1 (28.4 mm at a 1e-3 threshold;
        # 26.3 mm, end drift 98.6 mm / 2.5 deg against 13.9 / 0.2, with a 90-frame
        # baseline spin): the fused model holds the weak roll better than the spin model.
        return self.difodo.motion_between(
            RGBDFrame(depth=view.depth, depth_scale=1.0, **k),
            RGBDFrame(depth=depth, depth_scale=frame.depth_scale, **k),
        )

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Fuse an accepted frame at its pose; a lost one only forgets the velocity."""
        if not ok:
            self.velocity = np.eye(4)
            return
        self.velocity = motion.T_prev_curr
        self._unfused += 1
        every = self._auto(frame.width).integrate_every
        if self.volume.frames_integrated and self._unfused < every:
            return  # tracked against the model, not fused into it
        self._unfused = 0
        t0 = time.thread_time()
        # Fusing the window is fusing the frame: voxels outside it project onto no depth.
        w = motion.pending
        color = frame.color if self.volume.color else None
        if color is not None and color.shape[:2] == frame.depth.shape:
            color = w.crop(color)
        elif color is not None:  # colour of another size: fuse the whole frame
            w = _Window(0, frame.height, 0, frame.width, (frame.fx, frame.fy, frame.cx, frame.cy))
        self.volume.integrate(
            w.crop(frame.depth), color, w.intrinsics, self.T_map_camera, frame.depth_scale
        )
        self.timing["integrate"] += time.thread_time() - t0
        self.frames_fused += 1
        self._since_mesh += 1
        self._last = (frame.seq, frame.stamp)
        if self.frames_fused == 1:
            self._load_kernels(frame, w)

    def _load_kernels(self, frame: RGBDFrame, window: _Window) -> None:
        """Load the ray cast's and DIFODO's compiled kernels with the frame that starts the
        model, which primes the graph outside a realtime run's clock, so that the second frame,
        inside it, does not pay for them: on the arc, in a fresh process, the second frame's CPU
        65.6 -> 19.2 ms (the next ones 14-16), the same poses bit for bit. The view rendered is
        thrown away; it changes no state."""
        s = window.scale
        self.volume.raycast(
            self.T_map_camera, window.track_intrinsics, window.width // s, window.height // s
        )
        if self.difodo is not None:
            depth = window.track(frame.depth)
            self.difodo.pyramid(RGBDFrame(depth=depth, depth_scale=frame.depth_scale))

    # --- the node ---------------------------------------------------------------------------
    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        with open3d_serial():  # bit-for-bit repeatable (see `serial`)
            out: list[tuple[str, Any]] = list(super().process(port, msg).items())
        every = self.params.mesh_every_frames
        if every and self._since_mesh >= every and self.ctx.is_read("mesh"):
            out.append(("mesh", self._mesh()))
        return out

    def finish(self) -> Emitted:
        """The final mesh, if some node reads it and the last one does not hold every frame."""
        if self.frames_fused == 0:
            self.ctx.log.warning("%s: no frame fused, no mesh", self.ctx.name)
            return None
        # nobody reads it in the default graph (the key-frame TSDF meshes): not extracting it
        # changes no output there and saves little (full revolution, peak RSS 654.7 -> 652.3 MB)
        wanted = self._since_mesh and self.ctx.is_read("mesh")
        return {"mesh": self._mesh()} if wanted else None

    def close(self) -> None:
        """Free the model once the stream is over: its voxels are not held while the rest of
        the graph finishes (room for 10,000 blocks in the default graph, 61 MB)."""
        self.volume.release()

    def _mesh(self) -> Mesh:
        m = self.volume.extract_mesh(self.params.weight_threshold)
        self.meshes_emitted += 1
        self._since_mesh = 0
        seq, stamp = self._last
        return m.message(seq, stamp)

    def summary(self) -> dict[str, Any]:
        n = max(self.frames_seen, 1)
        return {
            **super().summary(),
            "frames_fused": self.frames_fused,
            "meshes_emitted": self.meshes_emitted,
            "active_blocks": self.volume.active_blocks,
            "voxel_memory_mb": self.volume.memory_bytes / 1e6,
            **{f"{k}_ms_mean": 1000 * v / n for k, v in self.timing.items()},
        }
