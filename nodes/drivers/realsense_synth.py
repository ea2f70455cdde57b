"""Write a RealSense recording from arrays, through librealsense itself: a `software_device`
with a depth+IR "Stereo Module" and an "RGB Camera", recorded by the SDK's `recorder` (`.db3`
with librealsense 2.59). What the realsense node's tests and bench play back, with known
intrinsics, distortion and stamps; also a way to turn other data into a RealSense recording.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.realsense import open_sensors

rs = backends.require("realsense")


@dataclass
class Camera:
    """One stream's geometry: fx fy cx cy [px] and Brown-Conrady (OpenCV order) coefficients."""

    K: tuple[float, float, float, float]
    coeffs: list[float] = field(default_factory=lambda: [0.0] * 5)


@dataclass
class Frame:
    depth: np.ndarray  # HxW uint16 in depth units
    color: np.ndarray | None = None  # HxWx3 uint8 RGB
    ir: np.ndarray | None = None  # HxW uint8
    stamp_ms: float = 0.0


def _stream(sensor, kind, index, uid, fmt, bpp, size, fps, cam: Camera):
    intr = rs.intrinsics()
    intr.width, intr.height = size
    intr.fx, intr.fy, intr.ppx, intr.ppy = cam.K
    intr.model, intr.coeffs = rs.distortion.brown_conrady, list(cam.coeffs)
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.fmt, vs.bpp = kind, index, uid, fmt, bpp
    vs.width, vs.height, vs.fps, vs.intrinsics = size[0], size[1], fps, intr
    return sensor.add_video_stream(vs).as_video_stream_profile()


def write_recording(
    path: str | Path,
    frames: Iterable[Frame],
    depth_cam: Camera,
    color_cam: Camera | None = None,
    *,
    size: tuple[int, int],
    fps: int = 30,
    ir: bool = False,
    depth_units: float = 0.001,
    serial: str = "000000",
    paced: bool = False,
    compress: bool = True,
) -> Path:
    """Record `frames` (all of one size, `size` = (width, height)) to `path` (.db3).

    The recorder stores capture times: `paced` sends frames 1/fps apart so that real-time
    playback reproduces the rate; unpaced recordings only play well as fast as possible.
    `compress` is the recorder's own frame compression (on by default, as in the SDK).
    """
    dev, streams = _software_camera(depth_cam, color_cam, size, fps, ir, depth_units, serial)
    recorder = rs.recorder(str(path), dev, compress)
    sensors = open_sensors(streams)
    for sensor in sensors:
        sensor.start(lambda f: None)

    def send(kind, image, bpp, n, t):
        sensor, profile = streams[kind]
        f = rs.software_video_frame()
        f.pixels, f.stride, f.bpp = np.ascontiguousarray(image), size[0] * bpp, bpp
        f.timestamp, f.domain = t, rs.timestamp_domain.hardware_clock
        f.frame_number, f.profile, f.depth_units = n, profile, depth_units
        sensor.on_video_frame(f)

    for n, fr in enumerate(frames):
        send("depth", fr.depth, 2, n, fr.stamp_ms)
        if "ir" in streams:
            send("ir", fr.ir, 1, n, fr.stamp_ms)
        if "color" in streams:
            send("color", fr.color, 3, n, fr.stamp_ms)
        if paced:
            time.sleep(1.0 / fps)
    for sensor in sensors:
        sensor.stop()
        sensor.close()
    recorder.pause()
    del recorder  # the file is complete once the recorder is released
    return Path(path)


def _software_camera(depth_cam, color_cam, size, fps, ir, depth_units, serial):
    """A software device with a depth (+IR) and an optional colour sensor: the device and
    stream kind -> (sensor, profile)."""
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "rvdslam software camera")
    dev.register_info(rs.camera_info.serial_number, serial)
    stereo = dev.add_sensor("Stereo Module")
    dp = _stream(stereo, rs.stream.depth, 0, 0, rs.format.z16, 2, size, fps, depth_cam)
    stereo.add_read_only_option(rs.option.depth_units, depth_units)
    streams = {"depth": (stereo, dp)}
    if ir:
        ip = _stream(stereo, rs.stream.infrared, 1, 1, rs.format.y8, 1, size, fps, depth_cam)
        streams["ir"] = (stereo, ip)
    if color_cam is not None:
        rgb = dev.add_sensor("RGB Camera")
        cp = _stream(rgb, rs.stream.color, 0, 2, rs.format.rgb8, 3, size, fps, color_cam)
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0.0, 0.0, 0.0]
        dp.register_extrinsics_to(cp, ext)
        streams["color"] = (rgb, cp)
    return dev, streams
