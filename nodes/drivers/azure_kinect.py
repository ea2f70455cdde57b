"""Microsoft Azure Kinect source on Open3D's `AzureKinectSensor` (the k4a SDK at run time).

Open3D hands out an `RGBDImage` per capture: colour (RGB) and, with
`enable_align_depth_to_color`, depth on the colour grid in millimetres. It exposes neither the
device calibration nor the capture stamps, so intrinsics come from params or from an
`intrinsics.txt` (e.g. written by `rvdslam calibrate`), and stamps are host time at capture.
Without libk4a this module does not import, and `rvdslam nodes azure_kinect`, `check` and
`run` say what to install (exit 2) - Open3D would abort the process when connecting.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.backends import SensorError
from rvdslam.nodes.drivers.sensor_frames import azure_rgbd, camera_intrinsics
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.node import Emitted, Params, Source

o3d = backends.require("azure_kinect")


class AzureKinect(Source):
    """Microsoft Azure Kinect (Open3D + k4a): depth aligned to colour, given intrinsics."""

    outputs: ClassVar = {"frames": RGBDFrame}
    paced: bool = False  # the sensor sets the pace
    rate_hz: float = 30.0

    class Params(Params):
        device: int = Field(0, ge=0, description="device index")
        color_resolution: Literal["720P", "1080P", "1440P", "1536P", "2160P", "3072P"] = Field(
            "720P", description="colour resolution (K4A_COLOR_RESOLUTION_*)"
        )
        depth_mode: Literal[
            "NFOV_UNBINNED", "NFOV_2X2BINNED", "WFOV_2X2BINNED", "WFOV_UNBINNED"
        ] = Field("NFOV_UNBINNED", description="depth mode (K4A_DEPTH_MODE_*)")
        fps: Literal[5, 15, 30] = Field(30, description="camera rate [Hz]")
        intrinsics: str = Field(
            "", description="intrinsics.txt of the colour camera (fx fy cx cy [distortion])"
        )
        fx: float | None = Field(None, gt=0, description="focal length x [px] (over the file)")
        fy: float | None = Field(None, gt=0, description="focal length y [px] (over the file)")
        cx: float | None = Field(None, description="principal point x [px] (over the file)")
        cy: float | None = Field(None, description="principal point y [px] (over the file)")
        frames: int | None = Field(None, ge=1, description="stop after so many frames")
        timeout_s: float = Field(
            3.0, gt=0, le=600, description="no frame for so long: the sensor is gone [s]"
        )

    def setup(self) -> None:
        p = self.params
        path = str(self.ctx.input_path(p.intrinsics)) if p.intrinsics else ""
        self.K, self.distortion = camera_intrinsics(p.model_copy(update={"intrinsics": path}))
        self.rate_hz = float(p.fps)
        self.emitted = 0
        config = o3d.io.AzureKinectSensorConfig(
            {
                "color_format": "K4A_IMAGE_FORMAT_COLOR_MJPG",
                "color_resolution": f"K4A_COLOR_RESOLUTION_{p.color_resolution}",
                "depth_mode": f"K4A_DEPTH_MODE_{p.depth_mode}",
                "camera_fps": f"K4A_FRAMES_PER_SECOND_{p.fps}",
                "synchronized_images_only": "true",
            }
        )
        self.sensor = o3d.io.AzureKinectSensor(config)
        if not self.sensor.connect(p.device):
            raise SensorError(f"Azure Kinect {p.device}: cannot connect (is it plugged in?)")

    def generate(self) -> Iterator[Emitted]:
        p = self.params
        fx, fy, cx, cy = self.K
        while p.frames is None or self.emitted < p.frames:
            deadline = time.monotonic() + p.timeout_s
            while (rgbd := self.sensor.capture_frame(True)) is None:
                if time.monotonic() > deadline:
                    raise SensorError(f"Azure Kinect {p.device}: no frame for {p.timeout_s} s")
            stamp = time.time()
            color, depth = azure_rgbd(np.asarray(rgbd.color), np.asarray(rgbd.depth))
            yield {
                "frames": RGBDFrame(
                    seq=self.emitted,
                    stamp=stamp,
                    depth=depth.copy(),
                    color=color.copy(),
                    depth_scale=1000.0,
                    fx=fx,
                    fy=fy,
                    cx=cx,
                    cy=cy,
                    distortion=self.distortion,
                )
            }
            self.emitted += 1

    def summary(self) -> dict[str, Any]:
        return {"device": self.params.device, "frames": self.emitted}
