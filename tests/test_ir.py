"""IR as colour: the scaling, the gamma and the error when a frame has no IR."""

from __future__ import annotations

import numpy as np
import pytest

from rvdslam.nodes.filters.ir_to_color import IrToColor
from rvdslam.nodes.lib.messages import PosedFrame, RGBDFrame


def frame(ir, cls=RGBDFrame, **kw):
    h, w = ir.shape
    return cls(seq=7, stamp=1.0, depth=np.full((h, w), 1500, np.uint16), ir=ir, fx=1, fy=1, **kw)


def test_fixed_scaling_maps_the_same_value_to_the_same_grey_on_every_frame():
    ir = np.array([[0, 16384, 65535, 4096]], np.uint16)  # Kinect v2 IR range
    out = IrToColor(gamma=1.0).process("frames", frame(ir))["frames"]
    assert out.color.shape == (1, 4, 3) and out.color.dtype == np.uint8
    assert list(out.color[0, :, 0]) == [0, 64, 255, 16]
    assert (out.color[..., 0] == out.color[..., 2]).all()  # grey
    sqrt = IrToColor(gamma=0.5, full_scale=16384).process("frames", frame(ir))["frames"]
    assert list(sqrt.color[0, :, 1]) == [0, 255, 255, 128]  # sqrt(0.25) = 0.5


def test_percentile_scaling_stretches_each_frame():
    ir = np.arange(100, dtype=np.uint8).reshape(10, 10)  # RealSense y8
    out = IrToColor(scaling="percentile", low_pct=10, high_pct=90, gamma=1.0).process(
        "frames", frame(ir)
    )["frames"]
    g = out.color[..., 0].ravel()
    assert g[:10].max() == 0 and g[-10:].min() == 255 and 100 < g[50] < 155


def test_the_frame_keeps_its_kind_and_a_missing_ir_is_named():
    ir = np.zeros((4, 4), np.uint16)
    out = IrToColor(keep_raw=True).process("frames", frame(ir, PosedFrame))["frames"]
    assert isinstance(out, PosedFrame) and out.raw_depth is not None
    with pytest.raises(ValueError, match="frame 7 has no IR image"):
        IrToColor().process("frames", RGBDFrame(seq=7, stamp=0, depth=ir))
    with pytest.raises(ValueError, match="low_pct"):
        IrToColor(low_pct=50, high_pct=40)


def test_the_scenario_renders_an_ir_image_the_sun_does_not_touch():
    from rvdslam.nodes.drivers.scenario import Scenario

    scenario = Scenario(ir=True, frames=1, lighting="lab", noise=False)
    lab = scenario.frame(0, labels=True)
    sun = Scenario(ir=True, frames=1, lighting="sun_left", noise=False).frame(0)
    assert lab.ir.dtype == np.uint16 and lab.ir.shape == lab.depth.shape
    np.testing.assert_array_equal(lab.ir, sun.ir)  # active illumination: lighting plays no part
    assert not np.array_equal(lab.color, sun.color)
    target, cloth = lab.ir[scenario.last_labels == 1], lab.ir[scenario.last_labels == 2]
    assert np.median(target) > 500  # 2 m: reflectivity x 20000 / z^2 of order 10^3
    assert np.median(cloth) < np.median(target) / 5  # the black cloth behind stays dark
    assert Scenario(frames=1).frame(0).ir is None  # off by default
    off = IrToColor(enabled=False).process("frames", lab)["frames"]
    np.testing.assert_array_equal(off.color, lab.color)
