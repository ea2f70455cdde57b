"""What every tracker shares: ports, pose integration, tracking-lost checks, reset.

A concrete tracker implements `estimate(frame)`, returning the camera motion since the
previous frame (`T_prev_curr`) or None when it cannot tell; the base composes the pose,
rejects implausible jumps, and emits a `Pose` plus the `PosedFrame` the mapper consumes.

"Previous frame" is the last frame whose motion was accepted: a lost frame is given the pose
of the frame before it, so a tracker that skips it measures the next motion from the last
tracked frame. A tracker that keeps a reference (a key frame, a local map) returns the
state it would commit in `Motion.pending`; `after_pose` gets that Motion back with whether
the base accepted the estimate, and commits the state only then (no state hides in private
attributes between the two calls).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import Pose, PosedFrame, RGBDFrame
from rvdslam.runtime.node import Emitted, Params, Processor


class Motion(NamedTuple):
    """A tracker's answer for one frame."""

    T_prev_curr: np.ndarray | None  # None: tracking lost for this frame
    quality: float = float("nan")  # tracker-specific, documented by each tracker
    covariance: np.ndarray | None = None  # 6x6, order x y z rx ry rz
    pending: Any = None  # the tracker's state to commit in `after_pose` if the base accepts
    information: np.ndarray | None = None  # 6x6 information of the estimate, x y z rx ry rz


class TrackerParams(Params):
    max_jump_m: float = Field(
        0.10, gt=0, description="translation per frame above which a step is implausible [m]"
    )
    max_jump_deg: float = Field(
        10.0, gt=0, description="rotation per frame above which a step is implausible [deg]"
    )


class Tracker(Processor):
    """Base of every tracker: frames in, poses and posed frames out."""

    Params = TrackerParams
    inputs = {"frames": RGBDFrame}
    outputs = {"poses": Pose, "frames": PosedFrame}

    def setup(self) -> None:
        self.T_map_camera = np.eye(4)
        self.frames_seen = 0
        self.frames_lost = 0

    def estimate(self, frame: RGBDFrame) -> Motion:
        """Camera motion from the previous frame to this one (first frame: identity)."""
        raise NotImplementedError

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        motion = self.estimate(msg)
        self.frames_seen += 1
        ok = motion.T_prev_curr is not None and self._plausible(motion.T_prev_curr)
        if ok:
            self.T_map_camera = self.T_map_camera @ motion.T_prev_curr
        else:
            self.frames_lost += 1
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
        )
        fields = {f.name: getattr(msg, f.name) for f in dataclasses.fields(RGBDFrame)}
        posed = PosedFrame(**fields, pose=T, tracking_ok=ok, quality=float(motion.quality))
        return {"poses": pose, "frames": posed}

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Called after each frame with `self.T_map_camera` now its pose; `ok` False if lost.

        `motion` is what `estimate` returned for this frame (its `pending` state included).
        Trackers with a reference frame or local map update it here, so an estimate the
        base rejected (an implausible jump) never becomes the reference.
        """

    def _plausible(self, T: np.ndarray) -> bool:
        p = self.params
        return bool(
            np.all(np.isfinite(T))
            and np.linalg.norm(T[:3, 3]) <= p.max_jump_m
            and np.degrees(se3.rotation_angle(T)) <= p.max_jump_deg
        )

    def summary(self) -> dict[str, float]:
        lost = self.frames_lost / self.frames_seen if self.frames_seen else 0.0
        return {
            "frames_tracked": self.frames_seen,
            "frames_lost": self.frames_lost,
            "lost_fraction": lost,
        }
