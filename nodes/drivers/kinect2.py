"""Microsoft Kinect v2 source on libfreenect2 (through pylibfreenect2), as the thesis used it.

Depth (undistorted by libfreenect2), colour registered onto the depth image by
`Registration.apply` (512x424, as the thesis recorded), infrared undistorted onto the same
grid, and the device's own IR-camera intrinsics. The sensor runs at 30 Hz; `rate_hz: 15` keeps
every other frame. libfreenect2 is not packaged for Debian or PyPI: without it this module does
not import, and `rvdslam nodes kinect2`, `check` and `run` say what to install (exit 2).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.backends import SensorError
from rvdslam.nodes.drivers.sensor_frames import KINECT2_DEPTH_SIZE, Kinect2Params, kinect2_rgbd
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.node import Emitted, Params, Source

fn2 = backends.require("kinect2")

TICK_S = 1.25e-4  # libfreenect2 Frame::timestamp: "Unit: 0.125 millisecond"
PIPELINES = {
    "cpu": "CpuPacketPipeline",
    "opengl": "OpenGLPacketPipeline",
    "opencl": "OpenCLPacketPipeline",
    "cuda": "CudaPacketPipeline",
}


class Kinect2(Source):
    """Microsoft Kinect v2 (libfreenect2): depth, registered colour, IR, device intrinsics."""

    outputs: ClassVar = {"frames": RGBDFrame}
    paced: bool = False  # the sensor sets the pace
    rate_hz: float = 30.0

    class Params(Params):
        serial: str = Field("", description="device serial number (empty: the first)")
        pipeline: Literal["opengl", "opencl", "cuda", "cpu"] = Field(
            "cpu", description="libfreenect2 depth decoding pipeline"
        )
        rate_hz: Literal[30, 15] = Field(30, description="30 Hz, or 15 Hz by keeping every other")
        color: bool = Field(True, description="colour registered onto the depth image")
        ir: bool = Field(True, description="the IR amplitude image as RGBDFrame.ir")
        frames: int | None = Field(None, ge=1, description="stop after so many frames")
        timeout_s: float = Field(
            3.0, gt=0, le=600, description="no frame for so long: the sensor is gone [s]"
        )

    def setup(self) -> None:
        p = self.params
        self.rate_hz = float(p.rate_hz)
        self.emitted = self.received = 0
        self.fn = fn2.Freenect2()
        serials = [
            self.fn.getDeviceSerialNumber(i).decode() for i in range(self.fn.enumerateDevices())
        ]
        if not serials or (p.serial and p.serial not in serials):
            raise SensorError(
                f"no Kinect v2 ({p.serial or 'any'}) connected; found {serials or 'none'}"
            )
        self.serial = p.serial or serials[0]
        pipeline = getattr(fn2, PIPELINES[p.pipeline], None)
        if pipeline is None:
            raise SensorError(f"pipeline {p.pipeline!r}: not built into this libfreenect2")
        self.device = self.fn.openDevice(self.serial.encode(), pipeline=pipeline())
        kinds = fn2.FrameType.Ir | fn2.FrameType.Depth | (fn2.FrameType.Color if p.color else 0)
        self.listener = fn2.SyncMultiFrameListener(kinds)
        self.device.setIrAndDepthFrameListener(self.listener)
        if p.color:
            self.device.setColorFrameListener(self.listener)
            self.device.start()
        else:
            self.device.startStreams(rgb=False, depth=True)
        ir = self.device.getIrCameraParams()
        self.camera = Kinect2Params(ir.fx, ir.fy, ir.cx, ir.cy, ir.k1, ir.k2, ir.k3, ir.p1, ir.p2)
        self.registration = fn2.Registration(ir, self.device.getColorCameraParams())
        h, w = KINECT2_DEPTH_SIZE
        self.undistorted, self.registered = fn2.Frame(w, h, 4), fn2.Frame(w, h, 4)

    def _read(self) -> dict[str, Any]:
        """One frame set's RGBDFrame fields and stamp (the listener's buffers are released)."""
        p = self.params
        frames = self.listener.waitForNewFrame(milliseconds=int(p.timeout_s * 1000))
        if frames is None:
            raise SensorError(
                f"Kinect v2 {self.serial}: no frame for {p.timeout_s} s (disconnected?)"
            )
        try:
            depth = frames["depth"]
            if p.color:
                self.registration.apply(frames["color"], depth, self.undistorted, self.registered)
            else:
                self.registration.undistortDepth(depth, self.undistorted)
            fields = kinect2_rgbd(
                self.undistorted.asarray(dtype=np.float32).copy(),
                self.registered.asarray(dtype=np.uint8).copy() if p.color else None,
                frames["ir"].asarray().copy() if p.ir else None,
                self.camera,
            )
            fields["stamp"] = depth.timestamp * TICK_S
        finally:
            self.listener.release(frames)
        return fields

    def generate(self) -> Iterator[Emitted]:
        keep_every = 30 // self.params.rate_hz
        while self.params.frames is None or self.emitted < self.params.frames:
            fields = self._read()
            self.received += 1
            if (self.received - 1) % keep_every:
                continue
            yield {"frames": RGBDFrame(seq=self.emitted, **fields)}
            self.emitted += 1

    def close(self) -> None:
        self.device.stop()
        self.device.close()

    def summary(self) -> dict[str, Any]:
        return {"serial": self.serial, "frames": self.emitted, "received": self.received}
