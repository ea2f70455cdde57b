"""What every image filter shares: RGBDFrame in and out, and the unfiltered images kept on request.

A filter returns `msg.replace(depth=..., color=...)`, so the frame keeps its subclass (a
`PosedFrame` stays posed) and every other field. With `keep_raw` the frame also carries the
images as the sensor delivered them in `raw_depth` / `raw_color` - what the thesis's
FramePackage offered the viewer next to the filtered ones. It is off by default because it
doubles the bytes of every frame on every downstream link; after a chain of filters the raw
images are the first filter's input, not an intermediate stage.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.node import Emitted, Params, Processor


class FilterParams(Params):
    keep_raw: bool = Field(
        False, description="also carry the unfiltered depth/colour (raw_depth, raw_color)"
    )


class ImageFilter(Processor):
    """Base of the RGB-D image filters: subclasses implement `apply(frame)`."""

    Params = FilterParams
    inputs = {"frames": RGBDFrame}
    outputs = {"frames": RGBDFrame}

    def apply(self, msg: RGBDFrame) -> dict[str, Any]:
        """The changed fields of the filtered frame (depth, colour, ...)."""
        raise NotImplementedError

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        changes = self.apply(msg)
        if self.params.keep_raw:
            changes["raw_depth"] = msg.raw_depth if msg.raw_depth is not None else msg.depth
            changes["raw_color"] = msg.raw_color if msg.raw_color is not None else msg.color
        return {"frames": msg.replace(**changes)}


def depth_limits(z_min: float, z_max: float, depth_scale: float) -> tuple[int, int]:
    """Inclusive uint16 depth bounds of z_min <= z <= z_max [m], exact for decimal bounds.

    Comparing integers avoids float rounding at the bounds: 2.3 m at scale 1000 keeps 2300.
    """
    lo = int(np.ceil(z_min * depth_scale - 1e-6))
    hi = int(np.floor(z_max * depth_scale + 1e-6))
    return max(lo, 0), min(hi, 65535)


# Masks are OpenCV's uint8 (255 kept): a 512x424 box filter took 3.0 ms a frame in numpy's
# comparisons and `where`, 0.46 ms with inRange and copyTo, with the same output
# (`BoxFilter().process` on a frame of recordings/scenario-arc, 200 calls, thread time).
def in_range(depth: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """uint8 mask, 255 where lo <= depth <= hi."""
    import cv2  # lazily: `rvdslam check` and `nodes` import the filters

    if depth.size == 0:  # a box outside the image (OpenCV refuses an empty image)
        return np.zeros(depth.shape, np.uint8)
    return cv2.inRange(depth, lo, hi)


def keep_where(image: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """`image` where the uint8 mask `keep` (its size, or resized to it) is set, 0 elsewhere."""
    import cv2

    if image.size == 0:
        return image.copy()
    if keep.shape != image.shape[:2]:
        keep = cv2.resize(keep, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
    return cv2.copyTo(image, keep, np.zeros_like(image))
