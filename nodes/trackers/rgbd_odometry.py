"""Open3D's dense RGB-D odometry (photometric and/or geometric), multi-scale."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal, NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.lib.serial import open3d_serial
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams

if TYPE_CHECKING:
    import open3d as o3d


class RgbdOdometryParams(TrackerParams):
    method: Literal["PointToPlane", "Hybrid", "Intensity"] = Field(
        "PointToPlane", description="PointToPlane (depth), Intensity (colour) or Hybrid (both)"
    )
    iterations: list[Annotated[int, Field(ge=1)]] = Field(
        [10, 5, 3], min_length=1, description="iterations per pyramid level, coarsest first"
    )
    depth_max: float = Field(3.0, gt=0, description="depth beyond this is ignored [m]")
    depth_diff: float = Field(
        0.07, gt=0, description="depth difference above which a pixel pair is an outlier [m]"
    )
    depth_huber_delta: float = Field(0.05, gt=0, description="Huber threshold on depth [m]")
    intensity_huber_delta: float = Field(
        0.1, gt=0, description="Huber threshold on intensity [0-1 grey level]"
    )
    reference: Literal["frame", "keyframe"] = Field(
        "keyframe", description="align to the previous frame, or to a key frame"
    )
    keyframe_m: float = Field(
        0.05, ge=0, description="new key frame when translation from it exceeds this [m]"
    )
    keyframe_deg: float = Field(
        5.0, ge=0, description="new key frame when rotation from it exceeds this [deg]"
    )
    keyframe_fitness: float = Field(
        0.6, ge=0, le=1, description="new key frame when the fitness drops below this"
    )
    min_fitness: float = Field(
        0.3, ge=0, le=1, description="tracking lost when the fitness is below this"
    )
    min_valid_fraction: float = Field(
        0.005, ge=0, le=1, description="tracking lost when a smaller fraction of depth is valid"
    )
    reanchor_after: int = Field(
        3, ge=1, description="consecutive lost frames after which the current one is the reference"
    )


class _Aligned(NamedTuple):
    """A frame's images and its fitness, made the reference in `after_pose` if due."""

    image: o3d.t.geometry.RGBDImage
    fitness: float = float("nan")


class RgbdOdometry(Tracker):
    """Open3D tensor RGB-D odometry, frame to frame or frame to key frame.

    `rgbd_odometry_multi_scale` with PointToPlane, Intensity or Hybrid residuals (the
    photometric and geometric family of dvo_slam), the frame's own intrinsics and a
    constant-velocity initial guess. Quality is the fitness: the fraction of the frame's valid
    depth pixels (within `depth_max`) with a correspondence at the finest level; a degenerate
    scene, a fitness below `min_fitness` or too little valid depth is tracking lost. Frames
    without colour fall back to PointToPlane.

    Defaults: PointToPlane to key frames, the most accurate here both on the rendered
    scenario (a tumbling, flat-shaded target under a fixed light breaks the brightness
    constancy of the photometric terms) and on real Kinect frames (`bench/trackers.py`).
    """

    Params = RgbdOdometryParams

    def setup(self) -> None:
        from open3d.t.pipelines import odometry as _odometry  # Open3D: on build, not on load

        super().setup()
        p = self.params
        self.criteria = [_odometry.OdometryConvergenceCriteria(n) for n in p.iterations]
        self.loss = _odometry.OdometryLossParams(
            depth_outlier_trunc=p.depth_diff,
            depth_huber_delta=p.depth_huber_delta,
            intensity_huber_delta=p.intensity_huber_delta,
        )
        self.ref: o3d.t.geometry.RGBDImage | None = None
        self.T_map_ref = np.eye(4)
        self.velocity = np.eye(4)  # last accepted frame-to-frame motion
        self.consecutive_lost = 0
        self.keyframes = 0  # references taken (every frame in `frame` mode)
        self.last_rmse = float("nan")
        self._warned_no_color = False

    def estimate(self, frame: RGBDFrame) -> Motion:
        import open3d as o3d
        from open3d.t.pipelines import odometry as _odometry

        if np.count_nonzero(frame.depth) < self.params.min_valid_fraction * frame.depth.size:
            return Motion(None, quality=0.0)
        image = self._rgbd(frame)
        if self.ref is None:
            return Motion(np.eye(4), quality=1.0, pending=_Aligned(image, 1.0))
        T_prev_ref = np.linalg.inv(self.T_map_camera) @ self.T_map_ref
        guess = se3.inv(T_prev_ref) @ self.velocity  # T_ref_curr if the velocity holds
        method = self.params.method
        if frame.color is None and method != "PointToPlane":
            if not self._warned_no_color:
                self.ctx.log.warning("%s: frames without colour, using PointToPlane", self.ctx.name)
                self._warned_no_color = True
            method = "PointToPlane"
        try:
            with open3d_serial():  # bit-for-bit repeatable sums (see `serial`)
                result = _odometry.rgbd_odometry_multi_scale(
                    image,
                    self.ref,
                    o3d.core.Tensor(frame.K, o3d.core.float64),
                    o3d.core.Tensor(guess, o3d.core.float64),
                    float(frame.depth_scale),
                    self.params.depth_max,
                    self.criteria,
                    getattr(_odometry.Method, method),
                    self.loss,
                )
        except RuntimeError:  # degenerate system (too few correspondences)
            return Motion(None, quality=0.0, pending=_Aligned(image))
        # Open3D's fitness counts correspondences over all pixels: relate it to valid ones.
        valid = np.count_nonzero(
            (frame.depth > 0) & (frame.depth < self.params.depth_max * frame.depth_scale)
        )
        fitness = min(1.0, float(result.fitness) * frame.depth.size / max(valid, 1))
        self.last_rmse = float(result.inlier_rmse)
        if fitness < self.params.min_fitness:
            return Motion(None, quality=fitness, pending=_Aligned(image, fitness))
        T_ref_curr = result.transformation.numpy()
        return Motion(T_prev_ref @ T_ref_curr, quality=fitness, pending=_Aligned(image, fitness))

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Keep the velocity of an accepted frame; make the frame the reference when due."""
        p, aligned = self.params, motion.pending
        if ok:
            self.velocity = motion.T_prev_curr
            self.consecutive_lost = 0
            T = se3.inv(self.T_map_ref) @ self.T_map_camera  # the accepted T_ref_curr
            new_ref = (
                self.ref is None
                or p.reference == "frame"
                or np.linalg.norm(T[:3, 3]) > p.keyframe_m
                or np.degrees(se3.rotation_angle(T)) > p.keyframe_deg
                or aligned.fitness < p.keyframe_fitness
            )
        else:
            self.velocity = motion.T_prev_curr  # the step the base coasted by (or identity)
            self.consecutive_lost += 1
            new_ref = aligned is not None and (
                self.ref is None or self.consecutive_lost >= p.reanchor_after
            )
        if new_ref:
            self.ref, self.T_map_ref = aligned.image, self.T_map_camera.copy()
            self.keyframes += 1
            self.consecutive_lost = 0

    def summary(self) -> dict[str, float]:
        return {**super().summary(), "keyframes": self.keyframes, "last_rmse_m": self.last_rmse}

    def _rgbd(self, frame: RGBDFrame) -> o3d.t.geometry.RGBDImage:
        """Open3D images of the frame, copied (Open3D would share the message's buffers,
        which the bus may recycle while this frame is still the reference)."""
        import cv2
        import open3d as o3d

        depth = np.array(frame.depth, dtype=np.uint16, order="C", copy=True)
        if frame.color is None:
            color = np.zeros((*frame.depth.shape, 3), np.uint8)
        elif frame.color.shape[:2] != frame.depth.shape:
            color = cv2.resize(
                frame.color, (frame.width, frame.height), interpolation=cv2.INTER_AREA
            )
        else:
            color = np.array(frame.color, dtype=np.uint8, order="C", copy=True)
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(color), o3d.t.geometry.Image(depth))
