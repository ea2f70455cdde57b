"""BoxFilter of the thesis (5.5.2.3, table 5-2): keep only a box in pixel rows/columns and depth.

A pixel survives when u_min <= u <= u_max, v_min <= v <= v_max and z_min <= z <= z_max (bounds
inclusive, u from the left, v from the top, z in metres); everything else gets depth 0, so the
lab background and the target's stand never reach the tracker or the mapper. The defaults are
the values of the thesis's tests (table 6-7).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, model_validator

from rvdslam.nodes.filters.base import (
    FilterParams,
    ImageFilter,
    depth_limits,
    in_range,
    keep_where,
)
from rvdslam.nodes.lib.messages import RGBDFrame


class BoxFilterParams(FilterParams):
    u_min: int = Field(40, ge=0, description="first kept column, from the left [px]")
    u_max: int = Field(450, ge=0, description="last kept column, from the left [px]")
    v_min: int = Field(100, ge=0, description="first kept row, from the top [px]")
    v_max: int = Field(424, ge=0, description="last kept row, from the top [px]")
    z_min: float = Field(0.0, ge=0, description="smallest kept depth [m]")
    z_max: float = Field(2.3, gt=0, description="largest kept depth [m]")
    blank_color: bool = Field(
        True, description="black out the colour where depth was cut (off: colour untouched)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> BoxFilterParams:
        for lo, hi in (("u_min", "u_max"), ("v_min", "v_max"), ("z_min", "z_max")):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"{lo} must not exceed {hi}")
        return self


class BoxFilter(ImageFilter):
    """Cut the frame to a pixel box and a depth range (the thesis's BoxFilter)."""

    Params = BoxFilterParams
    params: BoxFilterParams
    # read per frame: safe to change mid-run
    live_params = ("u_min", "u_max", "v_min", "v_max", "z_min", "z_max", "blank_color")

    def apply(self, msg: RGBDFrame) -> dict[str, Any]:
        p = self.params
        lo, hi = depth_limits(p.z_min, p.z_max, msg.depth_scale)
        rows = slice(p.v_min, p.v_max + 1)
        cols = slice(p.u_min, p.u_max + 1)
        crop = msg.depth[rows, cols]
        keep_crop = in_range(crop, lo, hi)
        depth = np.zeros_like(msg.depth)
        depth[rows, cols] = keep_where(crop, keep_crop)
        changes: dict[str, Any] = {"depth": depth}
        if p.blank_color and msg.color is not None:
            keep = np.zeros(msg.depth.shape, dtype=np.uint8)
            # invalid (0) depth inside the box is not "cut": its colour stays
            keep[rows, cols] = keep_crop | in_range(crop, 0, 0)
            changes["color"] = keep_where(msg.color, keep)
        return changes
