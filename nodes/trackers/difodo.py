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
import time
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams

NOMINAL_FPS = 30.0  # frame rate the paper's noise constants were tuned at [Hz]
MAX_DEPTH_DIFF = 0.1  # neighbours further than this in depth are not averaged [m]
LOST_PATIENCE = 5  # lost frames in a row after which the newest frame becomes the reference
MIN_LEVEL_POINTS = 12  # fewer usable pixels on a coarse level: skip it (2 per unknown)


# --- 'auto' settings per image width -------------------------------------------------------
class _Auto(NamedTuple):
    downsample: int
    ctf_levels: int


# (smallest image width, settings), widest first. Measured with bench/difodo_defaults.py
# (ATE; rate in CPU time of the tracking thread; occlusion test at 8):
# - 640x480, redkitchen-50 (real Kinect, 50 frames): downsample 1 / 5 levels 12.2 mm at 22 Hz,
#   downsample 2 / 5 levels 12.7 mm at 80 Hz (4x the rate for 0.5 mm; 3 / 4 / 5 levels
#   alike). Issue 12 found downsample 2 / 5 levels better on a 700-frame room too (73 mm
#   against 80 mm for 1 / 4).
# - 512x424, the scenario (box-filtered as graphs/default.yaml): downsample 2 doubles the
#   error (60 deg arc: 17.5-18.2 mm against 8.9-9.6 mm with the test off); 3 levels are as
#   good as 4 or 5 and cheapest.
AUTO_SETTINGS: tuple[tuple[int, _Auto], ...] = (
    (600, _Auto(2, 5)),
    (0, _Auto(1, 3)),
)
_GAUSS5 = np.outer([1.0, 4.0, 6.0, 4.0, 1.0], [1.0, 4.0, 6.0, 4.0, 1.0]).astype(np.float32) / 256


# --- the node ---------------------------------------------------------------------------------
class DifodoParams(TrackerParams):
    downsample: Annotated[int, Field(ge=1, le=8)] | Literal["auto"] = Field(
        "auto",
        description="take every n-th pixel before the pyramid (2: 640x480 -> 320x240), 1-8;"
        " auto: by image width (AUTO_SETTINGS) [px]",
    )
    ctf_levels: Annotated[int, Field(ge=1, le=8)] | Literal["auto"] = Field(
        "auto", description="coarse-to-fine pyramid levels solved, 1-8; auto: by image width [1]"
    )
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
        8.0,
        ge=0,
        le=100,
        description="warp: occluded if this many pixel footprints behind the nearest, 0 off [1]",
    )
    # Measured with bench/difodo_defaults.py and the quarter revolution of
    # tests/test_quarter_revolution.py (90 deg, 675 frames, 3 levels): slope 0 / 4 / 8 / 16 gave
    # ATE 34 / 79 (4 levels) / 29 / 33 mm and end drift 9.1 / 4.5 / 3.9 / 5.8 deg; on a 60 deg
    # arc 1 and 2 were worst (184 and 123 mm). On redkitchen-50 (downsample 2, 5 levels) slope
    # 4 / 8 / 16 / 0: 13.0 / 12.7 / 12.8 / 14.1 mm. Issue 12 found 0 better than 4 on a
    # 700-frame room (66 against 80 mm); 8 is not measured there.
    min_valid_points: int = Field(
        100,
        ge=7,
        description="fewest usable pixels at the finest level, else tracking is lost [px]",
    )
    max_condition: float = Field(
        1e8, gt=1, description="normal-matrix condition above which tracking is lost [1]"
    )  # real Kinect frames: < 200; a perfect plane: infinite


class _Settings(NamedTuple):
    """Pyramid settings in force for one image width ('auto' resolved)."""

    downsample: int
    ctf_levels: int


class _Solution(NamedTuple):
    T: np.ndarray  # T_prev_curr
    quality: float  # finest-level weighted RMS residual [m]
    covariance: np.ndarray  # 6x6, per frame: residual variance x (J^T W J)^-1
    information: np.ndarray  # 6x6 J^T W J of the finest level (W: the noise model's weights)
    # both of delta in T @ exp(delta) once `_right_increment` has converted them


def _right_increment(left: _Solution) -> _Solution:
    """Covariance and information of the solve's increment exp(d) @ T re-expressed for
    T @ exp(d), the Motion convention (delta in the current camera frame): d_left = Ad(T) d."""
    R, t = left.T[:3, :3], left.T[:3, 3]
    ad = np.zeros((6, 6))
    ad[:3, :3] = ad[3:, 3:] = R
    ad[:3, 3:] = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]]) @ R
    ad_inv = np.linalg.inv(ad)
    return left._replace(
        covariance=ad_inv @ left.covariance @ ad_inv.T, information=ad.T @ left.information @ ad
    )


class _Pending(NamedTuple):
    """What `estimate` hands `after_pose` to commit if the base accepts the frame."""

    pyramid: tuple[list[np.ndarray], list[np.ndarray]]  # this frame's depth and intrinsics
    xi_next: np.ndarray  # the next frame's predicted twist, if this one is accepted


def settings_for(p: DifodoParams, width: int) -> _Settings:
    """The params with every 'auto' replaced by the AUTO_SETTINGS row for this image width."""
    auto = next(row for min_width, row in AUTO_SETTINGS if width >= min_width)
    return _Settings(
        auto.downsample if p.downsample == "auto" else p.downsample,
        auto.ctf_levels if p.ctf_levels == "auto" else p.ctf_levels,
    )


class Difodo(Tracker):
    """DIFODO dense depth odometry (Jaimez 2015): range flow, coarse to fine, numba kernels."""

    Params = DifodoParams
    kernels_ready = False  # per process: the numba kernels are compiled or loaded

    def setup(self) -> None:
        super().setup()
        self._old: list[np.ndarray] | None = None  # last tracked frame's pyramid, finest first
        self._old_k: list[np.ndarray] = []
        self._T_map_old = np.eye(4)  # the reference frame's pose
        self._lost_run = 0  # consecutive lost frames
        self._xi_pred = np.zeros(6)  # previous per-frame twist, in the current camera frame
        self.last_valid_points = 0  # pixels in the last solved level's system
        self._quality_sum, self._quality_n = 0.0, 0

    # --- per frame -----------------------------------------------------------------------
    def pyramid(self, frame: RGBDFrame) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Depth per level (finest first) and (fx, fy, cx, cy) per level."""
        from rvdslam.nodes.trackers.difodo_kernels import (  # numba: on use
            pyramid_down,
            subsample_depth,
        )

        p = self.params
        s = settings_for(p, frame.width)
        depth = np.ascontiguousarray(frame.depth)
        if not Difodo.kernels_ready:
            self._load_kernels(depth)
        level = subsample_depth(depth, 1.0 / frame.depth_scale, s.downsample, p.max_depth)
        k = np.array([frame.fx, frame.fy, frame.cx, frame.cy], dtype=np.float64) / s.downsample
        levels, ks = [level], [k]
        for _ in range(1, s.ctf_levels):
            level = pyramid_down(level, _GAUSS5, MAX_DEPTH_DIFF)
            k = k / 2.0
            levels.append(level)
            ks.append(k)
        return levels, ks

    def _load_kernels(self, depth: np.ndarray) -> None:
        """Compile the kernels (or load them from numba's disk cache) on a tiny image of the
        frame's depth type, saying so when it compiles: about 20 s on the first run only."""
        from rvdslam.nodes.trackers.difodo_kernels import se3_exp, se3_log, uncached_kernels

        missing = uncached_kernels()
        if missing:
            self.ctx.log.info("%s: compiling kernels (first run only)", self.ctx.name)
        t0 = time.perf_counter()
        tiny = np.zeros((12, 16), depth.dtype)
        tiny.flags.writeable = depth.flags.writeable  # read-only arrays compile apart
        Difodo.kernels_ready = True
        warm = Difodo(ctf_levels=2, downsample=1, occlusion_slope=1.0)
        levels, ks = warm.pyramid(RGBDFrame(depth=tiny, fx=10.0, fy=10.0, cx=8.0, cy=6.0))
        warm._solve(levels, ks, levels, ks, np.zeros(6), _Settings(1, 2))
        se3_log(se3_exp(np.zeros(6)))
        if missing:
            self.ctx.log.info(
                "%s: kernels compiled in %.1f s, cached for the next runs",
                self.ctx.name,
                time.perf_counter() - t0,
            )

    def estimate(self, frame: RGBDFrame) -> Motion:
        """Motion since the previous frame, measured from the last tracked one; quality =
        weighted RMS range-flow residual [m].

        `information` is J^T W J of the finest level (order x y z rx ry rz, per frame), the
        evidence each motion direction had; `pending` the frame's pyramid and prediction.
        """
        from rvdslam.nodes.trackers.difodo_kernels import se3_log

        new, new_k = self.pyramid(frame)
        pending = _Pending((new, new_k), np.zeros(6))
        old, old_k = self._old, self._old_k
        if np.count_nonzero(new[0]) < self.params.min_valid_points:
            return Motion(None, pending=pending)  # too little depth to track
        if old is None or old[0].shape != new[0].shape:
            return Motion(np.eye(4), quality=0.0, covariance=np.zeros((6, 6)), pending=pending)
        found = self._solve(
            old, old_k, new, new_k, self._xi_pred, settings_for(self.params, frame.width)
        )
        if found is None:
            return Motion(None, pending=pending)
        self._quality_sum += found.quality
        self._quality_n += 1
        xi = se3_log(found.T)
        R = found.T[:3, :3]
        pending = pending._replace(xi_next=np.concatenate([R.T @ xi[:3], R.T @ xi[3:]]))
        # From the previous frame's pose: it differs from the reference's after lost frames
        # (the base carried them with the motion model).
        T_prev_old = np.linalg.inv(self.T_map_camera) @ self._T_map_old
        return Motion(
            T_prev_old @ found.T,
            quality=found.quality,
            covariance=found.covariance,
            pending=pending,
            information=found.information,
        )

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Commit this frame as the reference if the base accepted its motion.

        A lost frame leaves the last tracked frame as the reference (the next motion is
        measured from it), until LOST_PATIENCE frames in a row are lost: then tracking
        restarts from the newest frame, so a scene that changed during the loss is picked
        up again (the motion during the loss is not recovered).
        """
        pending: _Pending = motion.pending
        self._lost_run = 0 if ok else self._lost_run + 1
        if ok or self._old is None or self._lost_run >= LOST_PATIENCE:
            if np.count_nonzero(pending.pyramid[0][0]):
                self._old, self._old_k = pending.pyramid
                self._T_map_old = self.T_map_camera.copy()
            self._xi_pred = pending.xi_next if ok else np.zeros(6)
        else:
            self._xi_pred = np.zeros(6)

    def motion_between(
        self, old: RGBDFrame, new: RGBDFrame, xi_pred: np.ndarray | None = None
    ) -> Motion:
        """Camera motion from `old` to `new` (two depth images of one camera), leaving the
        tracker's own state alone: for aligning a frame against a synthesised view."""
        old_levels, old_k = self.pyramid(old)
        new_levels, new_k = self.pyramid(new)
        prior = np.zeros(6) if xi_pred is None else np.asarray(xi_pred, dtype=float)
        found = self._solve(
            old_levels, old_k, new_levels, new_k, prior, settings_for(self.params, new.width)
        )
        if found is None:
            return Motion(None, quality=float("nan"))
        return Motion(
            found.T,
            quality=found.quality,
            covariance=found.covariance,
            information=found.information,
        )

    def _solve(
        self,
        old: list[np.ndarray],
        old_k: list[np.ndarray],
        new: list[np.ndarray],
        new_k: list[np.ndarray],
        xi_pred: np.ndarray,
        s: _Settings,
    ) -> _Solution | None:
        """Coarse to fine from the predicted twist `xi_pred`; None if the finest level fails."""
        from rvdslam.nodes.trackers.difodo_kernels import (
            normal_equations,
            se3_exp,
            se3_log,
            warp_depth,
        )

        p = self.params
        fps = NOMINAL_FPS
        acc = np.eye(4)
        xi_acc = np.zeros(6)
        quality, cov, ata = float("nan"), np.zeros((6, 6)), np.zeros((6, 6))
        for level in range(s.ctf_levels):
            i = s.ctf_levels - 1 - level  # pyramid index, coarsest first
            warped = (
                new[i]
                if level == 0
                else warp_depth(new[i], acc, new_k[i], old_k[i], p.occlusion_slope)
            )
            xi_res = xi_pred - xi_acc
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
        return _right_increment(_Solution(acc, quality, cov, ata))

    def summary(self) -> dict[str, float]:
        out = super().summary()
        if self._quality_n:
            out["mean_residual_m"] = self._quality_sum / self._quality_n
        return out
