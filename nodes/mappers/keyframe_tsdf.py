"""Key-frame TSDF mapper: fuses key frames and re-fuses them when the pose graph corrects them.

After a loop closure the key frames' poses change; a TSDF fused with the old poses would hold
two shifted copies of the surface. This mapper keeps the key frames it received, their depth
and colour PNG-compressed (lossless: a rebuild fuses the very same images) - a revolution at
5 deg per key frame is about 72 frames, 78 MB raw and 4.9 MB so (box-filtered 512x424 scenario
frames, x16; 10 ms to encode a key frame, 4 ms to decode it, CPU) - and, when corrected
poses arrive on `poses` (`Pose.seq` = the key frame's seq, as `pose_graph/keyframe_poses`
sends them), rebuilds the volume from all key frames at their newest poses: lazily, before
the next key frame is fused (`rebuild_on_update`), before a mesh is emitted, and at the end
of the stream. The fusion, meshing and emission are those of the `tsdf` mapper (this class
extends it), on the same `TsdfVolume`.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import Mesh, PointCloud, Pose, PosedFrame
from rvdslam.nodes.mappers.tsdf import Tsdf, TsdfParams
from rvdslam.runtime.codec import Compression, decode, encode
from rvdslam.runtime.node import Emitted

# depth and colour lossless, at PNG level 1 (level 3: 10 % smaller, 20 % slower to encode)
PNG = Compression("png")


class StoredKeyframe(NamedTuple):
    """A key frame as the mapper keeps it: the message with its images compressed, and its
    newest pose apart (a correction changes the pose only, not the stored images)."""

    payload: bytes
    pose: np.ndarray

    @classmethod
    def of(cls, frame: PosedFrame) -> StoredKeyframe:
        return cls(encode(frame, compression=PNG), np.asarray(frame.pose))

    def frame(self) -> PosedFrame:
        """The key frame as received, at its newest pose."""
        msg, _ = decode(self.payload)
        assert isinstance(msg, PosedFrame)
        return msg.replace(pose=self.pose)


class KeyframeTsdfParams(TsdfParams):
    rebuild_on_update: bool = Field(
        True, description="re-fuse before the next key frame after a correction (off: at the end)"
    )


class KeyframeTsdf(Tsdf):
    """TSDF of key frames, re-fused from their corrected poses after each loop closure."""

    Params = KeyframeTsdfParams
    inputs = {"keyframes": PosedFrame, "poses": Pose}
    outputs = {"mesh": Mesh, "cloud": PointCloud}
    required_inputs = ("keyframes",)
    params: KeyframeTsdfParams

    def setup(self) -> None:
        super().setup()
        self.keyframes: dict[int, StoredKeyframe] = {}  # seq -> key frame (pose: the newest)
        self.pending: dict[int, np.ndarray] = {}  # corrections for key frames not yet received
        self.dirty = False  # some stored key frame's pose changed since the volume was built
        self.rebuilds = 0
        self.rebuild_s = 0.0
        self.corrections = 0

    def process(self, port: str, msg: PosedFrame | Pose) -> Emitted:
        if port == "poses":
            assert isinstance(msg, Pose)
            self.corrections += 1
            kf = self.keyframes.get(msg.seq)
            if kf is None:
                self.pending[msg.seq] = np.array(msg.T, dtype=float)
            elif not np.array_equal(kf.pose, msg.T):
                self.keyframes[msg.seq] = kf._replace(pose=np.array(msg.T, dtype=float))
                self.dirty = True
            return None
        assert isinstance(msg, PosedFrame)
        if not msg.tracking_ok:
            self.frames_skipped += 1
            return None
        if msg.seq in self.pending:
            msg = msg.replace(pose=self.pending.pop(msg.seq))
        self.keyframes[msg.seq] = StoredKeyframe.of(msg)
        if self.dirty and self.params.rebuild_on_update:
            self.rebuild()  # includes the new key frame
            return self._maybe_emit()
        return super().process("frames", msg)

    def rebuild(self) -> None:
        """Clear the volume and fuse every stored key frame at its newest pose."""
        t0 = time.perf_counter()
        self.volume.reset()
        for stored in self.keyframes.values():
            kf = stored.frame()
            self.fuse(kf)
            self._last = (kf.seq, kf.stamp)
        self.dirty = False
        self._since_mesh = max(self._since_mesh, 1)  # the volume changed: a final mesh is due
        self.rebuilds += 1
        self.rebuild_s += time.perf_counter() - t0

    def _maybe_emit(self) -> Emitted:
        p = self.params
        self._since_mesh += 1
        due = (p.mesh_every_frames and self._since_mesh >= p.mesh_every_frames) or (
            p.mesh_every_s and time.monotonic() - self._last_mesh_time >= p.mesh_every_s
        )
        return self._emit() if due else None

    def _emit(self) -> list[tuple[str, Any]]:
        if self.dirty:
            self.rebuild()
        return super()._emit()

    def finish(self) -> Emitted:
        if self.dirty:
            self.rebuild()
        return super().finish()

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out.update(
            keyframes=len(self.keyframes),
            corrections=self.corrections,
            rebuilds=self.rebuilds,
            rebuild_ms_mean=1000 * self.rebuild_s / self.rebuilds if self.rebuilds else None,
        )
        return out
