"""Infrared as colour: put a frame's IR image into its colour channels, for photometric trackers
and the mapper where sunlight ruins the colour image (a time-of-flight or structured-light
camera's IR is lit by its own emitter, not by the sun).

IR is scaled to 0..1 - by a fixed full-scale value (the same mapping on every frame, which
keeps the brightness constancy that photometric odometry assumes) or per frame between two
percentiles - then gamma-corrected (0.5 lifts the dark, far parts of a scene whose amplitude
falls with the square of distance) and written as grey RGB.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from rvdslam.nodes.filters.base import FilterParams, ImageFilter
from rvdslam.nodes.lib.messages import RGBDFrame


class IrToColorParams(FilterParams):
    enabled: bool = Field(
        True, description="False: pass frames through unchanged (colour vs IR in one sweep)"
    )
    scaling: Literal["fixed", "percentile"] = Field(
        "fixed", description="fixed: full_scale for every frame; percentile: per frame"
    )
    full_scale: float | None = Field(
        None, gt=0, description="IR value shown white (None: the IR dtype's maximum)"
    )
    low_pct: float = Field(1.0, ge=0, lt=100, description="percentile shown black")
    high_pct: float = Field(99.0, gt=0, le=100, description="percentile shown white")
    gamma: float = Field(0.5, gt=0, le=5, description="output = scaled ** gamma")

    @model_validator(mode="after")
    def _order(self) -> IrToColorParams:
        if self.low_pct >= self.high_pct:
            raise ValueError(f"low_pct {self.low_pct} must be below high_pct {self.high_pct}")
        return self


class IrToColor(ImageFilter):
    """Infrared into the colour channels (normalised, gamma), for trackers that need colour."""

    Params = IrToColorParams
    params: IrToColorParams

    def apply(self, msg: RGBDFrame) -> dict[str, Any]:
        if not self.params.enabled:
            return {}
        if msg.ir is None:
            raise ValueError(
                f"frame {msg.seq} has no IR image: the source must deliver it (realsense "
                "ir: true, kinect2 ir: true, scenario ir: true)"
            )
        return {"color": ir_to_rgb(msg.ir, self.params)}


def ir_to_rgb(ir: np.ndarray, p: IrToColorParams) -> np.ndarray:
    """HxW IR of any integer or float dtype as HxWx3 uint8 grey."""
    x = ir.astype(np.float32)
    if p.scaling == "percentile":
        lo, hi = np.percentile(x, [p.low_pct, p.high_pct])
    else:
        lo = 0.0
        if p.full_scale is not None:
            hi = p.full_scale
        elif np.issubdtype(ir.dtype, np.integer):
            hi = float(np.iinfo(ir.dtype).max)
        else:
            hi = 1.0  # a float IR image is taken to be 0..1
    scaled = np.clip((x - lo) / max(float(hi - lo), 1e-12), 0.0, 1.0) ** p.gamma
    grey = np.rint(scaled * 255.0).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)
