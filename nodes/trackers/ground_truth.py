"""Ground-truth "tracker": the recording's own poses, for mapper-only studies."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.base import Motion, Tracker
from rvdslam.runtime.node import Params


class GroundTruthParams(Params):
    relative: bool = Field(
        True, description="poses relative to the first frame's ground truth (start at identity)"
    )


class GroundTruth(Tracker):
    """Passes the frames' ground-truth poses through, as a tracker would emit them.

    Needs a source that fills `gt_pose` (a TUM recording with groundtruth.txt, the
    scenario). Ground truth is trusted: no jump check. A frame without ground truth after
    some that had it is reported as tracking lost; a stream that never had any is an error.
    Quality is 1.0 for every frame with ground truth.
    """

    Params = GroundTruthParams
    constrains_motion = False  # ground truth needs no motion model

    def setup(self) -> None:
        super().setup()
        self.T_map_gt: np.ndarray | None = None  # inverse of the first ground truth, or I

    def estimate(self, frame: RGBDFrame) -> Motion:
        if frame.gt_pose is None:
            if self.T_map_gt is None:
                raise ValueError(
                    f"node {self.ctx.name!r} (ground_truth): frame seq {frame.seq} carries no "
                    "ground-truth pose; feed it from a source that provides one (a TUM "
                    "recording with groundtruth.txt, or the scenario), or pick another "
                    "tracker (e.g. type: difodo)"
                )
            return Motion(None, quality=0.0)
        gt = np.asarray(frame.gt_pose, dtype=float)
        if self.T_map_gt is None:
            self.T_map_gt = se3.inv(gt) if self.params.relative else np.eye(4)
        # Exact, not accumulated: the motion that takes the last pose onto this ground truth
        # (a general inverse, so rounding in the composed pose does not grow).
        return Motion(np.linalg.inv(self.T_map_camera) @ self.T_map_gt @ gt, quality=1.0)

    def _plausible(self, T: np.ndarray, steps: float = 1.0) -> bool:
        return bool(np.all(np.isfinite(T)))
