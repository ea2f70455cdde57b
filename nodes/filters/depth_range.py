"""Depth range filter: zero every depth outside z_min <= z <= z_max (metres, inclusive)."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from rvdslam.nodes.filters.base import (
    FilterParams,
    ImageFilter,
    depth_limits,
    in_range,
    keep_where,
)
from rvdslam.nodes.lib.messages import RGBDFrame


class DepthRangeParams(FilterParams):
    z_min: float = Field(0.0, ge=0, description="smallest kept depth [m]")
    z_max: float = Field(10.0, gt=0, description="largest kept depth [m]")
    blank_color: bool = Field(False, description="black out the colour where depth was cut")


class DepthRange(ImageFilter):
    """Keep only depths within [z_min, z_max] (a box filter without pixel bounds)."""

    Params = DepthRangeParams
    params: DepthRangeParams
    live_params = ("z_min", "z_max", "blank_color")  # read per frame: safe to change mid-run

    def apply(self, msg: RGBDFrame) -> dict[str, Any]:
        p = self.params
        lo, hi = depth_limits(p.z_min, p.z_max, msg.depth_scale)
        d = msg.depth
        keep = in_range(d, lo, hi)
        changes: dict[str, Any] = {"depth": keep_where(d, keep)}
        if p.blank_color and msg.color is not None:
            changes["color"] = keep_where(msg.color, keep | in_range(d, 0, 0))
        return changes
