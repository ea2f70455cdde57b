"""Payloads in Zenoh shared memory: byte for byte the wire format, and bytes when it is full."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh
from zenoh import shm

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime import codec
from rvdslam.runtime.shm import MIN_BYTES, ShmWriter


def frame(seq: int) -> RGBDFrame:
    depth = np.full((424, 512), seq, np.uint16)
    return RGBDFrame(seq=seq, depth=depth, color=np.zeros((424, 512, 3), np.uint8), fx=1.5)


@pytest.mark.parametrize(
    "msg",
    [frame(3), Pose(seq=1, T=np.eye(4)), RGBDFrame(depth=np.zeros((0, 4), np.uint16))],
    ids=["frame", "pose", "empty-array"],
)
def test_write_into_gives_the_bytes_of_to_bytes(msg: codec.Message) -> None:
    packed = codec.pack(msg, {"lseq": 7})
    out = bytearray(b"\xff" * packed.size)  # stale bytes, as in a reused buffer
    packed.write_into(memoryview(out))
    assert bytes(out) == packed.to_bytes() == codec.encode(msg, {"lseq": 7})


def test_a_full_pool_falls_back_to_bytes_and_loses_nothing() -> None:
    size = len(codec.encode(frame(0)))
    writer = ShmWriter(shm.ShmProvider.default_backend(size * 5 // 2))  # room for two frames
    held = [writer.payload(codec.pack(frame(i))) for i in range(5)]  # consumers hold them all
    kinds = [isinstance(p, zenoh.ZBytes) and p.as_shm() is not None for p in held]
    assert kinds == [True, True, False, False, False] and writer.fallbacks == 3
    for i, p in enumerate(held):
        raw = p.to_bytes() if isinstance(p, zenoh.ZBytes) else p
        msg, _ = codec.decode(raw)
        assert msg.seq == i and int(msg.depth[5, 5]) == i and msg.fx == 1.5
    del held
    assert writer.payload(codec.pack(frame(9))).as_shm() is not None  # freed ones are reused


def test_small_messages_go_as_bytes() -> None:
    packed = codec.pack(Pose(T=np.eye(4)))
    assert packed.size < MIN_BYTES
    assert ShmWriter().payload(packed) == packed.to_bytes()
