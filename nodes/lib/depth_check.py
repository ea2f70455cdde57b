"""Is the depth where a node can use it? A warning when most of a frame lies outside a range.

A wrong depth scale (a TUM folder read at 1000 units per metre instead of 5000) or a range
param that does not fit the scene otherwise shows only as a tracker that loses track or a
mapper that integrates nothing; this names the node, the range and the likely cause.
"""

from __future__ import annotations

import numpy as np

from rvdslam.nodes.lib.messages import RGBDFrame

MOST = 0.5  # warn when more than this share of the valid depth lies outside the range


def range_warning(frame: RGBDFrame, lo_m: float, hi_m: float, who: str) -> str | None:
    """A sentence when most valid depth of `frame` is outside [lo_m, hi_m], else None."""
    valid = frame.depth[frame.depth > 0]
    if valid.size == 0:
        return f"frame {frame.seq} has no valid depth at all"
    z = valid.astype(np.float64) / frame.depth_scale
    outside = float(np.mean((z < lo_m) | (z > hi_m)))
    if outside <= MOST:
        return None
    return (
        f"{outside:.0%} of the valid depth of frame {frame.seq} lies outside {lo_m:g}-{hi_m:g} m, "
        f"the range of {who} (median {np.median(z):.2f} m at depth_scale {frame.depth_scale:g} "
        "units per metre): is depth_scale right (TUM benchmark: 5000, Kinect/7-Scenes: 1000)?"
    )
