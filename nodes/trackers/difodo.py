"""DIFODO: dense depth-only visual odometry from the range-flow constraint.

Our implementation of Jaimez & Gonzalez-Jimenez, "Fast visual odometry for 3-D range
sensors" (IEEE T-RO 31(4), 2015), the thesis's tracker (4.3), following the structure of
MRPT's `CDifodo` but in the optical camera frame and with the frame's real intrinsics
(fx, fy, cx, cy scaled per pyramid level) instead of a field of view around a centred
principal point.

Per frame: a depth pyramid (depth-aware Gaussian downsampling); then coarse to fine, at each
level: warp the new depth image into the previous view with the motion estimated so far,
average old and warped depth, take depth derivatives along u, v (weighted by the 3-D
distance to each neighbour) and t, and solve the range-flow constraint

    Z_t + Z_u * du/dt + Z_v * dv/dt = dZ/dt

for the camera twist by weighted least squares, each pixel weighted by the inverse of its
measurement (depth noise ~ Z^2) plus linearisation (first and second derivatives) error.
Each level's solution is blended with the previous frame's velocity in the eigenbasis of its
covariance (poorly constrained directions keep the previous velocity), then composed.
The per-pixel work is in numba kernels (`difodo_kernels`); the 6x6 algebra is numpy.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams
from rvdslam.nodes.trackers.difodo_kernels import (
    normal_equations,
    pyramid_down,
    se3_exp,
    se3_log,
    subsample_depth,
    warp_depth,
)

NOMINAL_FPS = 30.0  # frame rate the paper's noise constants were tuned at [Hz]
MAX_DEPTH_DIFF = 0.1  # neighbours further than this in depth are not averaged [m]
LOST_PATIENCE = 5  # lost frames in a row after which the newest frame becomes the reference
MIN_LEVEL_POINTS = 12  # fewer usable pixels on a coarse level: skip it (2 per unknown)
_GAUSS5 = np.outer([1.0, 4.0, 6.0, 4.0, 1.0], [1.0, 4.0, 6.0, 4.0, 1.0]).astype(np.float32) / 256


# --- the node ---------------------------------------------------------------------------------
class DifodoParams(TrackerParams):
    downsample: int = Field(
        1,
        ge=1,
        le=8,
        description="take every n-th pixel before the pyramid (2: 640x480 -> 320x240) [px]",
    )
    ctf_levels: int = Field(4, ge=1, le=8, description="coarse-to-fine pyramid levels solved [1]")
    max_depth: float = Field(5.0, gt=0, description="depth beyond which pixels are ignored [m]")
    previous_speed_const_weight: float = Field(
        0.05, ge=0, le=10, description="velocity filter: constant weight of the previous speed [1]"
    )
    previous_speed_eig_weight: float = Field(
        0.5,
        ge=0,
        le=100,
        description="velocity filter: weight of the previous speed times covariance eigenvalue [1]",
    )
    occlusion_slope: float = Field(
        4.0,
        ge=0,
        le=100,
        description="warp: occluded if this many pixel footprints behind the nearest, 0 off [1]",
    )
    min_valid_points: int = Field(
        100,
        ge=7,
        description="fewest usable pixels at the finest level, else tracking is lost [px]",
    )
    max_condition: float = Field(
        1e8, gt=1, description="normal-matrix condition above which tracking is lost [1]"
    )  # real Kinect frames: < 200; a perfect plane: infinite


class Difodo(Tracker):
    """DIFODO dense depth odometry (Jaimez 2015): range flow, coarse to fine, numba kernels."""

    Params = DifodoParams

    def setup(self) -> None:
        super().setup()
        self._old: list[np.ndarray] | None = None  # last tracked frame's pyramid, finest first
        self._old_k: list[np.ndarray] = []
        self._new: tuple[list[np.ndarray], list[np.ndarray]] | None = None  # this frame's
        self._lost_run = 0  # consecutive lost frames
        self._xi_pred = np.zeros(6)  # previous per-frame twist, in the current camera frame
        self._xi_new = np.zeros(6)  # this frame's prediction for the next, if accepted
        self.last_valid_points = 0  # pixels in the last solved level's system
        self._quality_sum, self._quality_n = 0.0, 0

    # --- per frame -----------------------------------------------------------------------
    def pyramid(self, frame: RGBDFrame) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Depth per level (finest first) and (fx, fy, cx, cy) per level."""
        p = self.params
        step = p.downsample
        depth = np.ascontiguousarray(frame.depth)
        level = subsample_depth(depth, 1.0 / frame.depth_scale, step, p.max_depth)
        k = np.array([frame.fx, frame.fy, frame.cx, frame.cy], dtype=np.float64) / step
        levels, ks = [level], [k]
        for _ in range(1, p.ctf_levels):
            level = pyramid_down(level, _GAUSS5, MAX_DEPTH_DIFF)
            k = k / 2.0
            levels.append(level)
            ks.append(k)
        return levels, ks

    def estimate(self, frame: RGBDFrame) -> Motion:
        """Motion since the last tracked frame; quality = weighted RMS range-flow residual [m]."""
        new, new_k = self.pyramid(frame)
        self._new, self._xi_new = (new, new_k), np.zeros(6)
        old, old_k = self._old, self._old_k
        if np.count_nonzero(new[0]) < self.params.min_valid_points:
            return Motion(None)  # too little depth to track
        if old is None or old[0].shape != new[0].shape:
            return Motion(np.eye(4), quality=0.0, covariance=np.zeros((6, 6)))
        result = self._solve(old, old_k, new, new_k)
        if result is None:
            return Motion(None)
        T, quality, cov = result
        self._quality_sum += quality
        self._quality_n += 1
        xi = se3_log(T)
        R = T[:3, :3]
        self._xi_new = np.concatenate([R.T @ xi[:3], R.T @ xi[3:]])
        return Motion(T, quality=quality, covariance=cov)

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Commit this frame as the reference if the base accepted its motion.

        A lost frame leaves the last tracked frame as the reference (the next motion is
        measured from it), until LOST_PATIENCE frames in a row are lost: then tracking
        restarts from the newest frame, so a scene that changed during the loss is picked
        up again (the motion during the loss is not recovered).
        """
        self._lost_run = 0 if ok else self._lost_run + 1
        if ok or self._old is None or self._lost_run >= LOST_PATIENCE:
            if self._new is not None and np.count_nonzero(self._new[0][0]):
                self._old, self._old_k = self._new
            self._xi_pred = self._xi_new if ok else np.zeros(6)
        else:
            self._xi_pred = np.zeros(6)
        self._new = None

    def motion_between(
        self, old: RGBDFrame, new: RGBDFrame, xi_pred: np.ndarray | None = None
    ) -> Motion:
        """Camera motion from `old` to `new` (two depth images of one camera), leaving the
        tracker's own state alone: for aligning a frame against a synthesised view."""
        old_levels, old_k = self.pyramid(old)
        new_levels, new_k = self.pyramid(new)
        saved = self._xi_pred
        self._xi_pred = np.zeros(6) if xi_pred is None else np.asarray(xi_pred, dtype=float)
        try:
            solved = self._solve(old_levels, old_k, new_levels, new_k)
        finally:
            self._xi_pred = saved
        if solved is None:
            return Motion(None, quality=float("nan"))
        T, quality, covariance = solved
        return Motion(T, quality=quality, covariance=covariance)

    def _solve(
        self,
        old: list[np.ndarray],
        old_k: list[np.ndarray],
        new: list[np.ndarray],
        new_k: list[np.ndarray],
    ) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Coarse to fine: T_prev_curr, finest-level residual [m], 6x6 per-frame covariance."""
        p = self.params
        fps = NOMINAL_FPS
        acc = np.eye(4)
        xi_acc = np.zeros(6)
        quality, cov = float("nan"), np.zeros((6, 6))
        for level in range(p.ctf_levels):
            i = p.ctf_levels - 1 - level  # pyramid index, coarsest first
            warped = (
                new[i]
                if level == 0
                else warp_depth(new[i], acc, new_k[i], old_k[i], p.occlusion_slope)
            )
            xi_res = self._xi_pred - xi_acc
            ata, atb, btb, wsum, n = normal_equations(old[i], warped, old_k[i], xi_res, fps)
            self.last_valid_points = n
            finest = i == 0
            if (
                n < (p.min_valid_points if finest else MIN_LEVEL_POINTS)
                or not np.all(np.isfinite(ata))
                or np.linalg.cond(ata) > p.max_condition
            ):
                if finest:
                    return None  # degenerate: too little depth or unobservable motion
                continue  # a coarse level of a small target: let the finer levels solve
            xi = np.linalg.solve(ata, atb)
            res2 = max(float(xi @ ata @ xi - 2.0 * xi @ atb + btb), 0.0)
            ata_inv = np.linalg.inv(ata)
            cov = ata_inv * (res2 / (n - 6.0))
            quality = math.sqrt(res2 / wsum)

            # Velocity filter in the covariance eigenbasis (as MRPT's filterLevelSolution):
            # uncertain directions lean on the previous velocity, less so at finer levels.
            lam, basis = np.linalg.eigh(cov * fps * fps)  # eigenvalues in velocity units
            decay = math.exp(-level)
            c = p.previous_speed_eig_weight * decay * lam + p.previous_speed_const_weight * decay
            kb = basis.T @ xi
            kb_old = basis.T @ xi_res
            xi_f = basis @ ((kb + c * kb_old) / (1.0 + c))
            acc = se3_exp(xi_f) @ acc
            xi_acc = se3_log(acc)
        return acc, quality, cov

    def summary(self) -> dict[str, float]:
        out = super().summary()
        if self._quality_n:
            out["mean_residual_m"] = self._quality_sum / self._quality_n
        return out
