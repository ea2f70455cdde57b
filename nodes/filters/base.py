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
