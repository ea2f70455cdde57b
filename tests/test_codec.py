"""The wire format round-trips every message type; a version mismatch is a clear error."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rvdslam.nodes.lib.messages import Mesh, PointCloud, Pose, PosedFrame, RGBDFrame
from rvdslam.runtime import codec
from rvdslam.runtime.messages import Message, Status

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
dims = st.integers(1, 24)


@st.composite
def frames(draw, cls=RGBDFrame):
    h, w = draw(dims), draw(dims)
    kw = dict(
        seq=draw(st.integers(0, 2**40)),
        stamp=draw(finite),
        depth=draw(hnp.arrays(np.uint16, (h, w))),
        color=draw(st.none() | hnp.arrays(np.uint8, (h, w, 3))),
        depth_scale=draw(st.floats(1, 1e4)),
        fx=draw(finite),
        fy=draw(finite),
        cx=draw(finite),
        cy=draw(finite),
        distortion=draw(st.none() | hnp.arrays(np.float64, 5, elements=finite)),
        gt_pose=draw(st.none() | hnp.arrays(np.float64, (4, 4), elements=finite)),
        ir=draw(st.none() | hnp.arrays(np.uint16, (h, w))),
    )
    if cls is PosedFrame:
        kw.update(
            pose=draw(hnp.arrays(np.float64, (4, 4), elements=finite)),
            tracking_ok=draw(st.booleans()),
            quality=draw(finite),
        )
    return cls(**kw)


poses = st.builds(
    Pose,
    seq=st.integers(0, 2**31),
    stamp=finite,
    T=hnp.arrays(np.float64, (4, 4), elements=finite),
    covariance=st.none() | hnp.arrays(np.float64, (6, 6), elements=finite),
    tracking_ok=st.booleans(),
    quality=finite,
)
meshes = st.integers(0, 50).flatmap(
    lambda n: st.builds(
        Mesh,
        vertices=hnp.arrays(np.float32, (n, 3)),
        triangles=hnp.arrays(np.int32, (n, 3)),
        colors=st.none() | hnp.arrays(np.float32, (n, 3)),
    )
)
clouds = st.integers(0, 50).flatmap(
    lambda n: st.builds(
        PointCloud,
        points=hnp.arrays(np.float64, (n, 3), elements=finite),
        normals=st.none() | hnp.arrays(np.float32, (n, 3)),
    )
)
statuses = st.builds(
    Status,
    node=st.text(max_size=20),
    state=st.sampled_from(["running", "error"]),
    values=st.dictionaries(st.text(max_size=8), st.integers() | st.text(max_size=8)),
)


def assert_same(a: Message, b: Message) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert y.dtype == x.dtype and y.shape == x.shape
            np.testing.assert_array_equal(x, y)
        elif isinstance(x, float) and np.isnan(x):
            assert np.isnan(y)
        else:
            assert x == y, f.name


@settings(max_examples=60, deadline=None)
@given(st.one_of(frames(), frames(PosedFrame), poses, meshes, clouds, statuses))
def test_every_message_type_round_trips(msg: Message) -> None:
    decoded, header = codec.decode(codec.encode(msg, {"cap": 1.5}))
    assert_same(msg, decoded)
    assert header["meta"] == {"cap": 1.5}


@settings(max_examples=30, deadline=None)
@given(frames())
def test_png_compression_is_lossless(frame: RGBDFrame) -> None:
    decoded, _ = codec.decode(codec.encode(frame, compression="png"))
    assert_same(frame, decoded)


def test_jpeg_keeps_depth_exact_and_colour_close() -> None:
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:424, 0:512]  # a smooth image, as camera images mostly are
    color = np.stack([u / 2, v / 1.7, (u + v) / 3.7], axis=2).astype(np.uint8)
    frame = RGBDFrame(depth=rng.integers(0, 5000, (424, 512), np.uint16), color=color)
    raw, packed = codec.encode(frame), codec.encode(frame, compression="jpeg")
    decoded, _ = codec.decode(packed)
    np.testing.assert_array_equal(decoded.depth, frame.depth)
    assert np.abs(decoded.color.astype(int) - color).mean() < 2
    assert len(packed) < len(raw) / 2


def test_decoded_arrays_are_views_of_the_payload() -> None:
    frame = RGBDFrame(depth=np.arange(424 * 512, dtype=np.uint16).reshape(424, 512))
    payload = bytearray(codec.encode(frame))
    decoded, _ = codec.decode(payload)
    assert not decoded.depth.flags.owndata  # zero copy
    assert np.shares_memory(decoded.depth, np.frombuffer(payload, np.uint8))


def test_version_mismatch_is_a_clear_error() -> None:
    payload = bytearray(codec.encode(Pose()))
    struct.pack_into("<H", payload, 4, codec.WIRE_VERSION + 1)
    with pytest.raises(codec.CodecError, match="wire version .* run the same rvdslam version"):
        codec.decode(payload)


def test_garbage_is_a_clear_error() -> None:
    with pytest.raises(codec.CodecError, match="not an rvdslam message"):
        codec.decode(b"hello world, not a message")
    with pytest.raises(codec.CodecError, match="too short"):
        codec.decode(b"RV")
