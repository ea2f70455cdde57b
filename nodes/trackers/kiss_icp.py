"""KISS-ICP on points back-projected from depth, tuned for a camera a few metres away."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import camera, se3
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams


class KissIcpParams(TrackerParams):
    voxel_size: float = Field(0.02, gt=0, description="local-map voxel size [m]")
    max_range: float = Field(2.5, gt=0, description="points farther than this are dropped [m]")
    min_range: float = Field(0.1, ge=0, description="points nearer than this are dropped [m]")
    max_points_per_voxel: int = Field(5, ge=1, description="points kept per map voxel")
    initial_threshold: float = Field(
        0.05, gt=0, description="correspondence threshold before motion is seen [m]"
    )
    min_motion_th: float = Field(
        0.002, ge=0, description="motion below which the adaptive threshold ignores a step [m]"
    )
    fixed_threshold: float | None = Field(
        None, gt=0, description="fixed correspondence threshold instead of the adaptive one [m]"
    )
    max_num_iterations: int = Field(500, ge=1, description="ICP iterations per frame at most")
    convergence_criterion: float = Field(
        1e-4, gt=0, description="ICP stops when the update is smaller than this [m, rad]"
    )
    # One thread: KISS-ICP's parallel sums differ by ~1e-15 m between identical runs on two
    # threads (60 scenario frames), a seed for chaotic divergence over a revolution; one
    # thread is bit for bit repeatable at about 20% more time per frame (measured here).
    max_num_threads: int = Field(
        1, ge=0, description="ICP threads (0: all cores; 1: bit-for-bit repeatable)"
    )
    # Off for KISS-ICP: its point-to-map alignment is constrained by the local map (several
    # views), not by the one view the base analyses. Bench scene at 10 deg/s, one revolution,
    # in-process, with the view analysis at 3e-3: box_wing 17.6 -> 44.3 mm ATE (14 frames
    # flagged), cubesat 104.6 -> 409.7 mm (115), upper_stage 1018 -> 984 mm but end drift
    # 59 -> 125 deg; rgbd_odometry gains (upper_stage 440 -> 20 mm) and keeps it.
    degenerate_ratio: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="a direction whose view information is below this fraction of the "
        "strongest keeps the motion model's prediction (0: off, the default here) [1]",
    )
    stride: int = Field(2, ge=1, description="back-project every stride-th pixel [px]")
    min_points: int = Field(
        200, ge=1, description="tracking lost when fewer points are left after voxelising"
    )
    reanchor_after: int = Field(
        5, ge=1, description="consecutive lost frames after which the map restarts"
    )


class _Registered(NamedTuple):
    """A frame's registration, committed to the pipeline only if the base accepts it."""

    downsampled: np.ndarray  # the frame's map points (pipeline frame after `pose`)
    pose: np.ndarray  # the frame's pose in the pipeline's frame
    deviation: np.ndarray  # the prediction's error, for the adaptive threshold


class KissIcp(Tracker):
    """KISS-ICP point-to-map registration of each depth frame (geometry only).

    Deskewing is off (a depth frame has no per-point timestamps). Quality is the fraction of
    the frame's registration points within the correspondence threshold of the local map,
    after alignment. The map is updated only with frames whose motion was accepted; after
    `reanchor_after` lost frames in a row it restarts from the current frame.
    """

    Params = KissIcpParams

    def setup(self) -> None:
        from kiss_icp.config import KISSConfig  # kiss_icp and scipy: on build, not on load
        from kiss_icp.kiss_icp import KissICP as KissIcpPipeline

        super().setup()
        p = self.params
        self.config = KISSConfig(
            data={"max_range": p.max_range, "min_range": p.min_range, "deskew": False},
            mapping={"voxel_size": p.voxel_size, "max_points_per_voxel": p.max_points_per_voxel},
            registration={
                "max_num_iterations": p.max_num_iterations,
                "convergence_criterion": p.convergence_criterion,
                "max_num_threads": p.max_num_threads,
            },
            adaptive_threshold={
                "initial_threshold": p.initial_threshold,
                "min_motion_th": p.min_motion_th,
                "fixed_threshold": p.fixed_threshold,
            },
        )
        self.pipeline = KissIcpPipeline(self.config)
        self.T_map_kiss = np.eye(4)  # the pipeline's world frame in the map frame
        self.consecutive_lost = 0
        self.restarts = 0

    def estimate(self, frame: RGBDFrame) -> Motion:
        kiss, p = self.pipeline, self.params
        points = camera.backproject(
            frame.depth_m(), frame.fx, frame.fy, frame.cx, frame.cy, p.stride
        )
        if len(points) < p.min_points:
            return Motion(None, quality=0.0)
        points = kiss.preprocessor.preprocess(points, np.zeros(len(points)), np.eye(4))
        source, downsampled = kiss.voxelize(points)
        if len(source) < p.min_points:
            return Motion(None, quality=0.0)
        if kiss.local_map.empty():  # the first usable frame starts the map where we are
            self.T_map_kiss = self.T_map_camera.copy()
            pending = _Registered(downsampled, np.eye(4), np.eye(4))
            return Motion(np.eye(4), quality=1.0, pending=pending)
        # KissICP.register_frame, split so that the map only takes accepted poses.
        sigma = kiss.adaptive_threshold.get_threshold()
        # After lost frames the base carried the pose with the motion model: start from there.
        last = kiss.last_pose if not self.consecutive_lost else self._pipeline_pose()
        guess = last @ kiss.last_delta
        pose = kiss.registration.align_points_to_map(
            points=source,
            voxel_map=kiss.local_map,
            initial_guess=guess,
            max_correspondance_distance=3 * sigma,
            kernel=sigma,
        )
        quality = self._inlier_fraction(camera.transform(pose, source), 3 * sigma)
        # A general inverse: rounding in the composed pose must not grow from frame to frame.
        T_prev_curr = np.linalg.inv(self.T_map_camera) @ self.T_map_kiss @ pose
        pending = _Registered(downsampled, pose, se3.inv(guess) @ pose)
        return Motion(T_prev_curr, quality=quality, pending=pending)

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """The rest of `KissICP.register_frame` for an accepted frame; restarts when lost."""
        kiss, reg = self.pipeline, motion.pending
        if ok and reg is not None:
            # The accepted pose (the motion model's where the view is degenerate), and the
            # previous frame's (coasted by the base if it was lost).
            pose = self._pipeline_pose()
            last = (
                kiss.last_pose if not self.consecutive_lost else pose @ se3.inv(motion.T_prev_curr)
            )
            self.consecutive_lost = 0
            if not kiss.local_map.empty():
                kiss.adaptive_threshold.update_model_deviation(reg.deviation)
                kiss.last_delta = se3.inv(last) @ pose
            kiss.local_map.update(reg.downsampled, pose)
            kiss.last_pose = pose
            return
        self.consecutive_lost += 1
        if self.consecutive_lost >= self.params.reanchor_after and reg is not None:
            # Lost for good (the map no longer fits): restart the map from this frame.
            self.pipeline = type(self.pipeline)(self.config)
            self.pipeline.local_map.update(reg.downsampled, np.eye(4))
            self.T_map_kiss = self.T_map_camera.copy()
            self.consecutive_lost = 0
            self.restarts += 1

    def _pipeline_pose(self) -> np.ndarray:
        """The tracker's pose in the pipeline's world frame."""
        return np.linalg.inv(self.T_map_kiss) @ self.T_map_camera

    def _inlier_fraction(self, points_map: np.ndarray, radius: float) -> float:
        """Fraction of points with a local-map point within `radius` (a cheap fit figure)."""
        from scipy.spatial import cKDTree

        tree = cKDTree(self.pipeline.local_map.point_cloud())
        dist, _ = tree.query(points_map, k=1, distance_upper_bound=radius)
        return float(np.mean(np.isfinite(dist)))

    def summary(self) -> dict[str, float]:
        return {**super().summary(), "map_restarts": self.restarts}
