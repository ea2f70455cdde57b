"""Test nodes for the runtime's own tests (the real domain nodes live in rvdslam.nodes)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime.messages import Status
from rvdslam.runtime.node import Emitted, Params, Processor, Sink, Source


class FrameSource(Source):
    """Emits `count` synthetic 512x424 RGB-D frames whose depth encodes the sequence number."""

    class Params(Params):
        count: int = Field(100, ge=0, description="frames to emit")
        width: int = Field(512, ge=1)
        height: int = Field(424, ge=1)
        rate_hz: float = Field(30.0, gt=0, description="sensor rate for realtime mode [Hz]")
        color: bool = True

    outputs = {"frames": RGBDFrame}

    def setup(self) -> None:
        self.rate_hz = self.params.rate_hz
        p = self.params
        self._depth = np.full((p.height, p.width), 1000, np.uint16)
        self._color = np.zeros((p.height, p.width, 3), np.uint8) if p.color else None

    def generate(self) -> Iterator[Emitted]:
        for i in range(self.params.count):
            depth = self._depth.copy()
            depth[0, :4] = np.frombuffer(np.uint64(i).tobytes(), np.uint16)
            yield {
                "frames": RGBDFrame(
                    seq=i,
                    stamp=i / self.rate_hz,
                    depth=depth,
                    color=self._color,
                    fx=366.2,
                    fy=366.2,
                    cx=259.7,
                    cy=202.2,
                )
            }


def frame_number(frame: RGBDFrame) -> int:
    return int(np.frombuffer(np.ascontiguousarray(frame.depth[0, :4]).tobytes(), np.uint64)[0])


class SlowSink(Sink):
    """Records the sequence numbers it sees, sleeping `delay_s` per frame; writes them at finish."""

    class Params(Params):
        delay_s: float = Field(0.0, ge=0)
        path: str = "seen.json"
        fail_at: int = Field(-1, description="raise on this frame number (-1: never)")

    inputs = {"frames": RGBDFrame}

    def setup(self) -> None:
        self.seen: list[int] = []

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        n = frame_number(msg)
        if n == self.params.fail_at:
            raise RuntimeError(f"deliberate failure at frame {n}")
        self.seen.append(n)
        with open(self.ctx.path(self.params.path + ".partial"), "a") as f:
            f.write(f"{n}\n")
        if self.params.delay_s:
            time.sleep(self.params.delay_s)
        return None

    def finish(self) -> Emitted:
        self.ctx.path(self.params.path).write_text(json.dumps(self.seen))
        return None

    def summary(self) -> dict:
        return {"seen": len(self.seen), "first": self.seen[:1], "last": self.seen[-1:]}


class Relay(Processor):
    """Passes frames through and emits a Pose per frame (identity)."""

    inputs = {"frames": RGBDFrame}
    outputs = {"frames": RGBDFrame, "poses": Pose}

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        return {"frames": msg, "poses": Pose(seq=msg.seq, stamp=msg.stamp)}


class PoseSink(Sink):
    """Takes poses (for type-mismatch tests)."""

    inputs = {"poses": Pose}

    def process(self, port: str, msg: Pose) -> Emitted:
        return None


class CountingSink(Sink):
    """Counts frames; takes no params (for type-switch tests)."""

    inputs = {"frames": RGBDFrame}

    def setup(self) -> None:
        self.count = 0

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        self.count += 1
        return None


class StatusRecorder(Sink):
    """Writes the node names and states of the statuses it receives (for telemetry tests)."""

    class Params(Params):
        path: str = "statuses.json"

    inputs = {"status": Status, "frames": RGBDFrame}

    def setup(self) -> None:
        self.statuses: list[list] = []

    def process(self, port: str, msg) -> Emitted:
        if port == "status":
            self.statuses.append([msg.node, msg.state, msg.values.get("out", 0)])
        return None

    def finish(self) -> Emitted:
        self.ctx.path(self.params.path).write_text(json.dumps(self.statuses))
        return None
