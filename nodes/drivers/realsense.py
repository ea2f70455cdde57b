"""Intel RealSense source: a live camera or a RealSense recording, through librealsense.

A live camera is chosen by serial (or the first one found); a recording (`.db3`, which
librealsense 2.59 writes, or the older `.bag`) plays through the SDK's own playback, at the
recorded rate (`realtime_playback`) or as fast as the graph takes frames (nothing dropped).
Depth is aligned to colour or colour registered to depth with `rs.align`; intrinsics and
distortion come from the stream the others are aligned to; stamps are the frames' own
(hardware or global) time in seconds. Infrared (the left imager, the depth camera's view) fills
`RGBDFrame.ir`.

The SDK delivers depth, colour and IR as separate frames and its syncer hands out partial sets
while they arrive; one frame is emitted per depth frame, with the colour and IR whose stamps
are within half a period of it (or, failing that, the nearest ones seen, counted as
`unmatched`).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.backends import SensorError
from rvdslam.nodes.drivers.sensor_frames import opencv_distortion
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.lib.tum import RecordingError
from rvdslam.runtime.node import Emitted, Params, Source

rs = backends.require("realsense")

Preset = Literal["custom", "default", "hand", "high_accuracy", "high_density", "medium_density"]


KINDS = {rs.stream.depth: "depth", rs.stream.color: "color", rs.stream.infrared: "ir"}


class RealSense(Source):
    """Intel RealSense camera or recording (.db3/.bag): depth, colour, IR, device intrinsics."""

    outputs: ClassVar = {"frames": RGBDFrame}
    paced: bool = False  # the device (or the SDK's playback) sets the pace itself
    rate_hz: float = 30.0

    class Params(Params):
        path: str = Field("", description="recording (.db3/.bag) to play; empty: a live camera")
        serial: str = Field("", description="live camera's serial number (empty: the first)")
        realtime_playback: bool | None = Field(
            None,
            description="recording: at the recorded rate, or as fast as taken with every frame "
            "(None: as the graph's mode, realtime or lossless)",
        )
        width: int = Field(640, ge=1, le=4096, description="live stream width [px]")
        height: int = Field(480, ge=1, le=4096, description="live stream height [px]")
        fps: int = Field(30, ge=1, le=300, description="live stream rate [Hz]")
        color: bool = Field(True, description="deliver the colour stream")
        ir: bool = Field(False, description="deliver the left infrared stream as RGBDFrame.ir")
        align: Literal["depth_to_color", "color_to_depth", "none"] = Field(
            "depth_to_color", description="which image is resampled onto the other's grid"
        )
        visual_preset: Preset | None = Field(
            None, description="live D4xx depth preset (None: leave the device's)"
        )
        frames: int | None = Field(None, ge=1, description="stop after so many frames")
        timeout_s: float = Field(
            3.0, gt=0, le=600, description="no frame for so long: the sensor is gone [s]"
        )
        reconnect_s: float = Field(
            0.0, ge=0, le=3600, description="live: wait so long for a lost camera to return [s]"
        )

        @model_validator(mode="after")
        def _ir_on_depth_grid(self) -> RealSense.Params:
            if self.ir and self.color and self.align == "depth_to_color":
                raise ValueError(
                    "ir: the IR image is on the depth camera's grid; with colour use "
                    "align: color_to_depth (or none), or set color: false"
                )
            return self

    def setup(self) -> None:
        self.sensors: list[Any] = []
        self.emitted = self.unmatched = self.incomplete = self.dropped = self.reconnects = 0
        self.device: dict[str, str] = {}
        self.gate, self.stopping = threading.Event(), False
        self._start()

    # --- opening ------------------------------------------------------------------------
    def _device(self) -> Any:
        p = self.params
        if p.path:
            path = self.ctx.input_path(p.path)  # run folder, graph's folder, shipped data
            if not path.is_file():
                raise RecordingError(f"{path}: RealSense recording not found")
            try:
                dev = rs.context().load_device(str(path))
            except RuntimeError as exc:
                raise RecordingError(f"{path}: cannot play RealSense recording: {exc}") from None
            self.playback = dev.as_playback()
            self.playback.set_real_time(self._realtime())
            return dev
        devices = list(rs.context().query_devices())
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not devices or (p.serial and p.serial not in serials):
            who = f"serial {p.serial!r}" if p.serial else "any"
            raise SensorError(
                f"no RealSense camera ({who}) connected; found {serials or 'none'} "
                "(`rvdslam devices` lists every sensor)"
            )
        return devices[serials.index(p.serial) if p.serial else 0]

    def _realtime(self) -> bool:
        rt = self.params.realtime_playback
        return self.ctx.mode == "realtime" if rt is None else rt

    def _start(self) -> None:
        """Open the device, pick its streams and start them into the frame queue."""
        dev = self._device()
        self.device = {
            k: dev.get_info(getattr(rs.camera_info, k))
            for k in ("name", "serial_number")
            if dev.supports(getattr(rs.camera_info, k))
        }
        if not self.params.path and self.params.visual_preset is not None:
            preset = getattr(rs.rs400_visual_preset, self.params.visual_preset)
            dev.first_depth_sensor().set_option(rs.option.visual_preset, float(preset))
        chosen = self._profiles(dev)
        self._intrinsics(chosen)
        # the SDK starts reading a recording when the first sensor starts: frames of sensors
        # not started yet would be lost, so callbacks wait until every sensor is started
        self.queue: queue.Queue = queue.Queue(maxsize=8)
        self.gate, self.stopping = threading.Event(), False
        self.blocking = bool(self.params.path) and not self._realtime()
        self.sensors = open_sensors(chosen)
        for sensor in self.sensors:
            sensor.start(self._on_frame)
        self.gate.set()

    def _profiles(self, dev: Any) -> dict[str, tuple[Any, Any]]:
        """Stream kind -> (sensor, profile) for every wanted stream; errors name what exists."""
        p = self.params
        wanted = ["depth", *(["color"] if p.color else []), *(["ir"] if p.ir else [])]
        fmt = {"depth": rs.format.z16, "color": rs.format.rgb8, "ir": rs.format.y8}
        found: dict[str, tuple[Any, Any]] = {}
        modes: dict[str, set[str]] = {}
        for sensor in dev.query_sensors():
            for pr in sensor.get_stream_profiles():
                kind = KINDS.get(pr.stream_type())
                if kind is None or kind in found or (kind == "ir" and pr.stream_index() > 1):
                    continue
                vp = pr.as_video_stream_profile()
                modes.setdefault(kind, set()).add(f"{vp.width()}x{vp.height()}@{vp.fps()}")
                live_ok = (vp.width(), vp.height(), vp.fps(), vp.format()) == (
                    p.width,
                    p.height,
                    p.fps,
                    fmt[kind],
                )
                if p.path or live_ok:
                    found[kind] = (sensor, pr)
        lacking = [w for w in wanted if w not in found]
        if lacking:
            source = p.path or f"camera {self.device.get('serial_number', '')}"
            mode = "" if p.path else f" at {p.width}x{p.height}@{p.fps}"
            has = "; ".join(f"{k}: {', '.join(sorted(v))}" for k, v in modes.items()) or "none"
            raise RecordingError(
                f"{source}: no {', '.join(lacking)} stream{mode} (has {has})"
                + "".join(f"; set {w}: false" for w in lacking if w != "depth")
            )
        self.wanted = wanted
        return {k: found[k] for k in wanted}

    def _intrinsics(self, chosen: dict[str, tuple[Any, Any]]) -> None:
        p = self.params
        depth = chosen["depth"][1].as_video_stream_profile()
        self.rate_hz = float(depth.fps())
        self.half_period_ms = 500.0 / self.rate_hz
        onto = "color" if p.color and p.align == "depth_to_color" else "depth"
        intr = chosen[onto][1].as_video_stream_profile().get_intrinsics()
        self.intrinsics = (intr.fx, intr.fy, intr.ppx, intr.ppy)
        self.distortion = opencv_distortion(str(intr.model), intr.coeffs)
        registered = p.color and p.align != "none"
        self.align = rs.align(getattr(rs.stream, onto)) if registered else None
        self.composer = Composer()

    def _on_frame(self, frame: Any) -> None:
        """SDK callback (its thread): hand the frame over; playback waits, a camera drops."""
        self.gate.wait()
        if not self.blocking:
            try:
                self.queue.put_nowait(frame)
            except queue.Full:
                self.dropped += 1
            return
        while not self.stopping:
            try:
                self.queue.put(frame, timeout=0.1)
                return
            except queue.Full:
                continue

    # --- frames -------------------------------------------------------------------------
    def _next(self) -> Any | None:
        """The next SDK frame, None at the end of a recording; raises when a camera is gone."""
        p = self.params
        deadline = time.monotonic() + p.timeout_s
        while True:
            try:
                return self.queue.get(timeout=0.1)
            except queue.Empty:
                pass
            if p.path and self.playback.current_status() == rs.playback_status.stopped:
                if self.queue.empty():
                    return None
            elif time.monotonic() > deadline:
                if p.path:
                    raise SensorError(f"{p.path}: no frame for {p.timeout_s} s (broken recording?)")
                self._reconnect()
                deadline = time.monotonic() + p.timeout_s

    def _reconnect(self) -> None:
        p = self.params
        who = self.device.get("serial_number", p.serial) or "first camera"
        lost = f"RealSense {who}: no frame for {p.timeout_s} s (disconnected?)"
        if p.reconnect_s <= 0:
            raise SensorError(lost + "; set reconnect_s to wait for it to return")
        self.close()
        until = time.monotonic() + p.reconnect_s
        while time.monotonic() < until:
            try:
                self.params.serial = self.device.get("serial_number", p.serial)
                self._start()
                self.reconnects += 1
                return
            except SensorError:
                time.sleep(0.5)
        raise SensorError(f"{lost}; it did not return within reconnect_s={p.reconnect_s} s")

    def framesets(self) -> Iterator[Any]:
        """One frameset per depth frame, with the other streams' frames nearest in stamp."""
        matcher = StampMatcher(self.wanted, self.half_period_ms)
        while (frame := self._next()) is not None:
            kind = KINDS.get(frame.get_profile().stream_type())
            if kind in self.wanted:
                yield from self._composed(matcher.add(kind, frame.get_timestamp(), frame))
        yield from self._composed(matcher.flush())

    def _composed(self, sets: list[tuple[dict[str, Any], bool]]) -> Iterator[Any]:
        for frames, matched in sets:
            self.unmatched += not matched
            if len(frames) < len(self.wanted):
                self.incomplete += 1
                continue
            yield self.composer.frameset(list(frames.values()))

    def convert(self, fs: Any) -> RGBDFrame | None:
        """An RGBDFrame of a frameset (aligned as asked); None if a wanted stream is missing."""
        raw_depth = fs.get_depth_frame()
        stamp = raw_depth.get_timestamp() / 1000.0
        units = raw_depth.get_units()
        if not units > 0:
            raise SensorError(f"depth frame {raw_depth.get_frame_number()} has no depth units")
        ir = fs.get_infrared_frame()  # on the depth grid already: `rs.align` would resample it
        if self.align is not None:
            fs = self.align.process(fs)
        depth, color = fs.get_depth_frame(), fs.get_color_frame()
        if not depth or ("color" in self.wanted and not color) or ("ir" in self.wanted and not ir):
            self.incomplete += 1
            return None
        fx, fy, cx, cy = self.intrinsics
        return RGBDFrame(
            seq=self.emitted,
            stamp=stamp,
            depth=np.asanyarray(depth.get_data()).copy(),
            color=_rgb(color) if "color" in self.wanted else None,
            ir=np.asanyarray(ir.get_data()).copy() if "ir" in self.wanted else None,
            depth_scale=1.0 / units,
            fx=fx,
            fy=fy,
            cx=cx,
            cy=cy,
            distortion=None if self.distortion is None else self.distortion.copy(),
        )

    def generate(self) -> Iterator[Emitted]:
        for fs in self.framesets():
            frame = self.convert(fs)
            if frame is None:
                continue
            self.emitted += 1
            yield {"frames": frame}
            if self.params.frames is not None and self.emitted >= self.params.frames:
                return

    def length(self) -> int | None:
        return self.params.frames

    def close(self) -> None:
        self.stopping = True
        self.gate.set()
        for sensor in self.sensors:
            sensor.stop()
            sensor.close()
        self.sensors = []

    def summary(self) -> dict[str, Any]:
        return {
            "source": self.params.path or "live",
            "device": self.device,
            "frames": self.emitted,
            "unmatched": self.unmatched,
            "incomplete": self.incomplete,
            "dropped": self.dropped,
            "reconnects": self.reconnects,
            "rate_hz": self.rate_hz,
        }


def open_sensors(streams: dict[str, tuple[Any, Any]]) -> list[Any]:
    """Open each sensor once with all its chosen profiles; the sensors, in order."""
    sensors: list[Any] = []
    for sensor, _ in streams.values():
        if not any(sensor is s for s in sensors):
            sensor.open([pr for s, pr in streams.values() if s is sensor])
            sensors.append(sensor)
    return sensors


def _rgb(frame: Any) -> np.ndarray:
    """A colour frame as HxWx3 RGB (live streams are asked for rgb8; recordings may hold bgr8)."""
    image = np.asanyarray(frame.get_data())
    fmt = frame.get_profile().format()
    if fmt == rs.format.rgb8:
        return image.copy()
    if fmt == rs.format.bgr8:
        return image[..., ::-1].copy()
    raise SensorError(f"colour stream format {fmt} is not rgb8 or bgr8")


class StampMatcher:
    """Pairs each depth frame with the other streams' frames nearest in stamp.

    Frames arrive per stream in stamp order. A depth frame is complete once every other stream
    has a frame within `tol_ms` of it (matched) or one past that window (then the nearest seen
    is taken, unmatched); `flush` completes the rest at the end of the stream.
    """

    def __init__(self, kinds: list[str], tol_ms: float) -> None:
        self.others = [k for k in kinds if k != "depth"]
        self.tol = tol_ms
        self.depth: deque[tuple[float, Any]] = deque()
        self.recent: dict[str, deque[tuple[float, Any]]] = {k: deque(maxlen=4) for k in self.others}

    def add(self, kind: str, t: float, item: Any) -> list[tuple[dict[str, Any], bool]]:
        if kind == "depth":
            self.depth.append((t, item))
        else:
            self.recent[kind].append((t, item))
        out = []
        while self.depth and self._ready(self.depth[0][0]):
            out.append(self._take())
        return out

    def _ready(self, t: float) -> bool:
        for k in self.others:
            seen = self.recent[k]
            if not seen or (seen[-1][0] < t + self.tol and abs(seen[-1][0] - t) > self.tol):
                return False
        return True

    def _take(self) -> tuple[dict[str, Any], bool]:
        t, depth = self.depth.popleft()
        frames, matched = {"depth": depth}, True
        for k in self.others:
            if not self.recent[k]:
                matched = False
                continue
            best_t, best = min(self.recent[k], key=lambda e: abs(e[0] - t))
            frames[k] = best
            matched &= abs(best_t - t) <= self.tol
        return frames, matched

    def flush(self) -> list[tuple[dict[str, Any], bool]]:
        return [self._take() for _ in range(len(self.depth))]


class Composer:
    """Builds an SDK frameset from single frames (what `rs.align` takes), on the SDK's blocks."""

    def __init__(self) -> None:
        self.held: list[Any] = []
        self.block = rs.processing_block(self._compose)
        self.out = rs.frame_queue(2, keep_frames=True)
        self.block.start(self.out)

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(self.held))

    def frameset(self, frames: list[Any]) -> Any:
        self.held = frames
        self.block.invoke(frames[0])
        return self.out.wait_for_frame(2000).as_frameset()
