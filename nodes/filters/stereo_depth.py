"""Stereo depth: a stereo pair turned into an `RGBDFrame` with OpenCV's semi-global matching.

The pair is rectified from its calibration (`cv2.stereoRectify`, maps cached while the
calibration stays the same), SGBM matches the rectified images, and depth is f*B/disparity in
the rectified left camera, whose intrinsics the frame carries (no distortion left). Colour is
the rectified left image, so photometric trackers and the mapper use the frame unchanged.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import RGBDFrame, StereoPair
from rvdslam.runtime.node import Emitted, Params, Processor

# OpenCV's names of the SGBM variants (cv2 is imported where it is used: `rvdslam nodes`
# loads every node module)
MODES = {
    "sgbm": "STEREO_SGBM_MODE_SGBM",
    "hh": "STEREO_SGBM_MODE_HH",
    "3way": "STEREO_SGBM_MODE_SGBM_3WAY",
}


class StereoDepth(Processor):
    """Depth from a stereo pair (rectification from calibration, OpenCV SGBM)."""

    inputs: ClassVar = {"pairs": StereoPair}
    outputs: ClassVar = {"frames": RGBDFrame}

    class Params(Params):
        num_disparities: int = Field(
            64, ge=16, le=512, multiple_of=16, description="search range [px]"
        )
        min_disparity: int = Field(0, ge=-128, le=256, description="smallest disparity [px]")
        block_size: int = Field(5, ge=1, le=21, description="matched block side (odd) [px]")
        uniqueness: int = Field(10, ge=0, le=100, description="best match margin [%]")
        speckle_window: int = Field(100, ge=0, le=1000, description="speckle filter area [px]")
        speckle_range: int = Field(2, ge=0, le=64, description="speckle disparity spread [px]")
        lr_max_diff: int = Field(1, ge=-1, le=64, description="left-right check (-1: off) [px]")
        mode: Literal["sgbm", "hh", "3way"] = Field("sgbm", description="SGBM variant")
        z_max: float = Field(10.0, gt=0, le=100, description="depths beyond are dropped [m]")
        depth_scale: float = Field(1000.0, gt=0, description="output depth units per metre")

    def setup(self) -> None:
        import cv2

        p = self.params
        if p.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd, got {p.block_size}")
        channels = 1
        self.matcher = cv2.StereoSGBM.create(
            minDisparity=p.min_disparity,
            numDisparities=p.num_disparities,
            blockSize=p.block_size,
            P1=8 * channels * p.block_size**2,  # OpenCV's suggested smoothness penalties
            P2=32 * channels * p.block_size**2,
            disp12MaxDiff=p.lr_max_diff,
            uniquenessRatio=p.uniqueness,
            speckleWindowSize=p.speckle_window,
            speckleRange=p.speckle_range,
            mode=getattr(cv2, MODES[p.mode]),
        )
        self._key: bytes | None = None
        self.frames = 0
        self.valid_fraction = 0.0

    def _rectification(self, pair: StereoPair) -> dict[str, Any]:
        """Maps, rectified intrinsics and baseline of this calibration (cached)."""
        import cv2

        h, w = pair.left.shape[:2]
        parts = (pair.K_left, pair.K_right, pair.R, pair.T, pair.dist_left, pair.dist_right)
        key = b"".join(np.asarray(a if a is not None else [], np.float64).tobytes() for a in parts)
        if key != self._key:
            d1 = np.zeros(5) if pair.dist_left is None else np.asarray(pair.dist_left, float)
            d2 = np.zeros(5) if pair.dist_right is None else np.asarray(pair.dist_right, float)
            K1, K2 = np.asarray(pair.K_left, float), np.asarray(pair.K_right, float)
            R, T = np.asarray(pair.R, float), np.asarray(pair.T, float).reshape(3, 1)
            R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
                K1, d1, K2, d2, (w, h), R, T, alpha=0, flags=cv2.CALIB_ZERO_DISPARITY
            )
            maps = [
                cv2.initUndistortRectifyMap(K, d, Rr, P, (w, h), cv2.CV_32FC1)
                for K, d, Rr, P in ((K1, d1, R1, P1), (K2, d2, R2, P2))
            ]
            self.rect = {"maps": maps, "P": P1, "fB": -P2[0, 3]}  # P2[0,3] = -f * baseline
            self._key = key
        return self.rect

    def process(self, port: str, pair: StereoPair) -> Emitted:
        import cv2

        rect = self._rectification(pair)
        (lx, ly), (rx, ry) = rect["maps"]
        left = cv2.remap(np.ascontiguousarray(pair.left), lx, ly, cv2.INTER_LINEAR)
        right = cv2.remap(np.ascontiguousarray(pair.right), rx, ry, cv2.INTER_LINEAR)
        grey = [cv2.cvtColor(i, cv2.COLOR_RGB2GRAY) if i.ndim == 3 else i for i in (left, right)]
        disparity = self.matcher.compute(grey[0], grey[1]).astype(np.float32) / 16.0
        depth = depth_from_disparity(disparity, rect["fB"], self.params)
        self.frames += 1
        self.valid_fraction = float(np.mean(depth > 0))
        color = left if left.ndim == 3 else np.repeat(left[..., None], 3, axis=2)
        P = rect["P"]
        return {
            "frames": RGBDFrame(
                seq=pair.seq,
                stamp=pair.stamp,
                depth=depth,
                color=color,
                depth_scale=self.params.depth_scale,
                fx=float(P[0, 0]),
                fy=float(P[1, 1]),
                cx=float(P[0, 2]),
                cy=float(P[1, 2]),
                gt_pose=pair.gt_pose,
            )
        }

    def summary(self) -> dict[str, Any]:
        return {"frames": self.frames, "last_valid_fraction": self.valid_fraction}


def depth_from_disparity(disparity: np.ndarray, f_times_b: float, p: Any) -> np.ndarray:
    """uint16 depth (0 where unmatched or beyond z_max) of an SGBM disparity map [px]."""
    valid = disparity > max(p.min_disparity, 0) + 1e-3
    z = np.where(valid, f_times_b / np.where(valid, disparity, 1.0), 0.0)
    z = np.where(z <= p.z_max, z, 0.0)
    return np.clip(np.rint(z * p.depth_scale), 0, 65535).astype(np.uint16)
