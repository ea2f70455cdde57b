"""Lens undistortion with OpenCV: the frame's images resampled to an ideal pinhole camera.

Distortion coefficients are OpenCV's (k1 k2 p1 p2 [k3 [k4 k5 k6]]), taken from the `distortion`
param or, when that is unset, from the frame. The camera matrix is kept, so the output frame
has the same fx fy cx cy and no distortion. Colour is resampled bilinearly; depth with
nearest-neighbour, because interpolating across a depth edge invents points between the
foreground and the background. Float remap tables (nearest rounds, unlike the fixed-point
ones, which truncate) are computed once per camera and image size.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from rvdslam.nodes.filters.base import FilterParams, ImageFilter
from rvdslam.nodes.lib.messages import RGBDFrame


class UndistortParams(FilterParams):
    distortion: list[float] | None = Field(
        None,
        min_length=4,
        max_length=8,
        description="OpenCV coefficients k1 k2 p1 p2 [k3..k6]; unset: the frame's own",
    )


class Undistort(ImageFilter):
    """Remove lens distortion from depth (nearest) and colour (bilinear) with OpenCV."""

    Params = UndistortParams
    params: UndistortParams

    def setup(self) -> None:
        self._maps: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.frames_passed_through = 0

    def _map(self, K: np.ndarray, D: np.ndarray, size: tuple[int, int]):
        import cv2

        key = (tuple(K.ravel()), tuple(D), size)
        maps = self._maps.get(key)
        if maps is None:
            maps = cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)
            self._maps[key] = maps
        return maps

    def apply(self, msg: RGBDFrame) -> dict[str, Any]:
        import cv2

        coeffs = self.params.distortion if self.params.distortion is not None else msg.distortion
        D = np.zeros(0) if coeffs is None else np.asarray(coeffs, dtype=np.float64).ravel()
        if not np.any(D):
            self.frames_passed_through += 1
            return {"distortion": None}
        K = msg.K
        m1, m2 = self._map(K, D, (msg.width, msg.height))
        changes: dict[str, Any] = {
            "depth": cv2.remap(msg.depth, m1, m2, cv2.INTER_NEAREST),
            "distortion": None,
        }
        if msg.color is not None:
            h, w = msg.color.shape[:2]
            Kc = K
            if (w, h) != (msg.width, msg.height):
                sx, sy = w / msg.width, h / msg.height
                Kc = np.array(
                    [
                        [K[0, 0] * sx, 0.0, (K[0, 2] + 0.5) * sx - 0.5],
                        [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
                        [0.0, 0.0, 1.0],
                    ]
                )
            c1, c2 = self._map(Kc, D, (w, h))
            changes["color"] = cv2.remap(msg.color, c1, c2, cv2.INTER_LINEAR)
        return changes

    def summary(self) -> dict[str, Any]:
        return {"frames_without_distortion": self.frames_passed_through}
