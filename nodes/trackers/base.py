"""What every tracker shares: ports, pose integration, tracking-lost checks, reset.

A concrete tracker implements `estimate(frame)`, returning the camera motion since the
previous frame (`T_prev_curr`) or None when it cannot tell; the base composes the pose,
rejects implausible jumps, and emits a `Pose` plus the `PosedFrame` the mapper consumes.

"Previous frame" is the frame before: a lost frame is given the pose the motion model
predicts (or the previous pose, before the model has seen a motion), and a tracker that
skips it and measures the next motion from its last tracked frame returns that motion
relative to the previous frame's pose (`self.T_map_camera`), not to its reference's. A tracker that keeps a reference (a key frame, a local map) returns the
state it would commit in `Motion.pending`; `after_pose` gets that Motion back with whether
the base accepted the estimate, and commits the state only then (no state hides in private
attributes between the two calls).

Between the two the base keeps the target's motion model honest: a constant-spin model
(`rvdslam.nodes.lib.spin`) fitted to the accepted motions predicts each frame's motion, and
in the directions the view does not constrain (eigen-analysis of the estimate's information
matrix, `rvdslam.nodes.lib.degeneracy`) the prediction replaces the tracker's estimate, which
is noise there. The frame is then reported `degenerate`; the spin axis and rate are in the
summary.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import degeneracy, se3
from rvdslam.nodes.lib.messages import Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.lib.spin import ConstantSpin
from rvdslam.runtime.node import Emitted, Params, Processor


class Motion(NamedTuple):
    """A tracker's answer for one frame."""

    T_prev_curr: np.ndarray | None  # None: tracking lost for this frame
    quality: float = float("nan")  # tracker-specific, documented by each tracker
    covariance: np.ndarray | None = None  # 6x6, order x y z rx ry rz
    pending: Any = None  # the tracker's state to commit in `after_pose` if the base accepts
    # 6x6 information of the estimate: of delta in T_prev_curr @ exp(delta) (x y z rx ry rz,
    # current camera frame); None: the base takes the point-to-plane information of the view
    information: np.ndarray | None = None


class TrackerParams(Params):
    max_jump_m: float = Field(
        0.10, gt=0, description="translation per frame above which a step is implausible [m]"
    )
    max_jump_deg: float = Field(
        10.0, gt=0, description="rotation per frame above which a step is implausible [deg]"
    )
    # Rendered 2 m views of every library target (end-on, 30 deg, side): the stage end-on
    # (roll, 2.7e-4), the sphere (7e-5) and the cubesat face-on (8e-5) are far below 3e-3;
    # the stage tilted or from the side 2.8-3.4e-3; geo, debris above 0.02. Over one
    # revolution of the stage at 30 deg/s (scenario, no lab, 180 frames) 3e-3 flagged 50 of
    # 180 frames and cut ATE from 925 to 679 mm (kiss_icp) and 357 to 288 mm (rgbd_odometry);
    # 1e-3 flagged none, 1e-2 made kiss_icp worse (1199 mm); geo: no frame flagged at 3e-3.
    degenerate_ratio: float = Field(
        3e-3,
        ge=0,
        lt=1,
        description="a direction whose information is below this fraction of the strongest "
        "is unconstrained: the motion model's prediction is kept there (0: off) [1]",
    )
    motion_window: int = Field(
        5, ge=1, description="accepted motions the constant-spin model averages [frames]"
    )
    coast_lost: bool = Field(
        True,
        description="a lost frame's pose follows the motion model's prediction (once it has "
        "seen a motion) instead of standing still",
    )
    information_stride: int = Field(
        4, ge=1, description="pixel step of the view's information matrix [px]"
    )


class Tracker(Processor):
    """Base of every tracker: frames in, poses and posed frames out."""

    Params = TrackerParams
    constrains_motion = True  # False: estimates are trusted as they are (ground truth)
    inputs = {"frames": RGBDFrame}
    outputs = {"poses": Pose, "frames": PosedFrame}

    def setup(self) -> None:
        self.T_map_camera = np.eye(4)
        self.frames_seen = 0
        self.frames_lost = 0
        self.frames_degenerate = 0
        self._prev_stamp: float | None = None  # stamp of the previous frame [s]
        self._period = 0.0  # the smallest gap between stamps so far [s] (0: none yet)
        self.spin = ConstantSpin(getattr(self.params, "motion_window", 1))

    def estimate(self, frame: RGBDFrame) -> Motion:
        """Camera motion from the previous frame to this one (first frame: identity)."""
        raise NotImplementedError

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        motion = self.estimate(msg)
        self.frames_seen += 1
        steps = self._periods_since(msg.stamp)
        ok = motion.T_prev_curr is not None and self._plausible(motion.T_prev_curr, steps)
        degenerate = False
        if ok:
            if self.constrains_motion and self.params.degenerate_ratio > 0:
                motion, degenerate = self._constrain(msg, motion)
            self.T_map_camera = self.T_map_camera @ motion.T_prev_curr
            # A degenerate view's motion holds the prediction where it is unconstrained: the
            # model learns the rest and keeps its own spin there (a sphere is degenerate in
            # every frame once its normals are smoothed, and would otherwise never learn).
            self.spin.update(motion.T_prev_curr, msg.stamp, self.T_map_camera)
        else:
            self.frames_lost += 1
            motion = self._coast(msg, motion)
        self.frames_degenerate += degenerate
        self.after_pose(msg, ok, motion)
        T = self.T_map_camera.copy()
        pose = Pose(
            seq=msg.seq,
            stamp=msg.stamp,
            T=T,
            covariance=motion.covariance,
            tracking_ok=ok,
            quality=float(motion.quality),
            gt_pose=msg.gt_pose,
            degenerate=degenerate,
            information=motion.information,
        )
        fields = {f.name: getattr(msg, f.name) for f in dataclasses.fields(RGBDFrame)}
        posed = PosedFrame(**fields, pose=T, tracking_ok=ok, quality=float(motion.quality))
        return {"poses": pose, "frames": posed}

    def _constrain(self, frame: RGBDFrame, motion: Motion) -> tuple[Motion, bool]:
        """The motion with the spin model's prediction in the directions the view leaves
        unconstrained, its information filled in; True if there were such directions."""
        p = self.params
        info = motion.information
        depth = frame.depth_m()
        if info is None:
            info = degeneracy.surface_information(depth, frame.K, p.information_stride)
        motion = motion._replace(information=info)
        if not self.spin.ready:
            return motion, False
        pivot, lever = degeneracy.view_extent(depth, frame.K, p.information_stride)
        constraint = degeneracy.analyse(info, pivot, lever, p.degenerate_ratio)
        if not constraint.degenerate:
            return motion, False
        T_pred = self.spin.predict(frame.stamp)
        T = degeneracy.keep_prediction(T_pred, motion.T_prev_curr, constraint)
        return motion._replace(T_prev_curr=T), True

    def _coast(self, frame: RGBDFrame, motion: Motion) -> Motion:
        """A lost frame's pose: carried by the spin model's prediction when it is ready,
        plausible and `coast_lost` is on (the target keeps turning while the tracker cannot
        see it), else held; `T_prev_curr` of the returned Motion is the step taken (identity
        if held). The prediction spans the time since the model's last frame, and is gated
        as a tracked step over that many frame periods is: frames dropped before a lost one
        are coasted over, not held (a 1-period gate held them and the pose fell behind)."""
        step = np.eye(4)
        if self.constrains_motion and self.params.coast_lost and self.spin.ready:
            step = self.spin.predict(frame.stamp)
            if not self._plausible(step, self._periods(self.spin.seconds_to(frame.stamp))):
                return motion._replace(T_prev_curr=np.eye(4))
            self.T_map_camera = self.T_map_camera @ step
            self.spin.coast(frame.stamp, self.T_map_camera)
        return motion._replace(T_prev_curr=step)

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Called after each frame with `self.T_map_camera` now its pose; `ok` False if lost.

        `motion` is what `estimate` returned for this frame (its `pending` state included),
        its `T_prev_curr` the motion the base accepted (the motion model's in degenerate
        directions; for a lost frame the model's step the pose coasted by, or identity):
        a tracker's state follows `self.T_map_camera`, not its own estimate.
        Trackers with a reference frame or local map update it here, so an estimate the
        base rejected (an implausible jump) never becomes the reference.
        """

    def _periods_since(self, stamp: float) -> float:
        """Frame periods since the previous frame (1 without a gap): a realtime run that
        dropped frames before the tracker sees larger steps, which are not jumps. The period
        is the smallest gap between stamps seen so far."""
        gap = stamp - self._prev_stamp if self._prev_stamp is not None else 0.0
        self._prev_stamp = stamp
        if gap > 0:
            self._period = min(self._period or gap, gap)
        return self._periods(gap)

    def _periods(self, seconds: float) -> float:
        """`seconds` in frame periods, at least 1 (1 before a period is known)."""
        return max(1.0, seconds / self._period) if self._period > 0 else 1.0

    def _plausible(self, T: np.ndarray, steps: float = 1.0) -> bool:
        """Finite, and within the per-frame jump limits times the frame periods it spans."""
        p = self.params
        return bool(
            np.all(np.isfinite(T))
            and np.linalg.norm(T[:3, 3]) <= p.max_jump_m * steps
            and np.degrees(se3.rotation_angle(T)) <= p.max_jump_deg * steps
        )

    def summary(self) -> dict[str, Any]:
        lost = self.frames_lost / self.frames_seen if self.frames_seen else 0.0
        return {
            "frames_tracked": self.frames_seen,
            "frames_lost": self.frames_lost,
            "lost_fraction": lost,
            "frames_degenerate": self.frames_degenerate,
            **self.spin.summary(),
        }
