"""Kinect v2: frame conversion on buffers shaped as libfreenect2 delivers them, and the
install message when libfreenect2 is missing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.sensor_frames import Kinect2Params, kinect2_ir, kinect2_rgbd
from rvdslam.runtime import cli
from tests.conftest import REPO, rvdslam, write_graph

H, W = 424, 512
# the order of magnitude of a real device's IrCameraParams (libfreenect2 reads them from it)
PARAMS = Kinect2Params(365.5, 365.2, 257.6, 205.1, k1=0.09, k2=-0.27, k3=0.095, p1=0.0, p2=0.0)


def test_depth_colour_and_intrinsics_from_registration_output():
    depth = np.full((H, W), 1999.6, np.float32)  # Registration.apply's `undistorted`, mm
    depth[0, :4] = [0.0, np.nan, np.inf, 70000.0]  # invalid, and beyond the uint16 range
    registered = np.zeros((H, W, 4), np.uint8)  # `registered`: BGRX on the depth grid
    registered[..., 0], registered[..., 1], registered[..., 2], registered[..., 3] = 10, 20, 30, 255
    f = kinect2_rgbd(depth, registered, None, PARAMS)
    assert f["depth"].dtype == np.uint16 and f["depth"].shape == (H, W)
    assert f["depth"][1, 1] == 2000 and list(f["depth"][0, :4]) == [0, 0, 0, 65535]
    assert f["color"].shape == (H, W, 3) and tuple(f["color"][5, 5]) == (30, 20, 10)  # RGB
    assert (f["fx"], f["fy"], f["cx"], f["cy"]) == (365.5, 365.2, 257.6, 205.1)
    assert f["distortion"] is None and f["depth_scale"] == 1000.0 and f["ir"] is None


def test_ir_is_scaled_to_uint16_and_undistorted_onto_the_depth_grid():
    flat = Kinect2Params(365.5, 365.2, 257.6, 205.1)
    ir = np.linspace(0, 70000, H * W, dtype=np.float32).reshape(H, W)  # 0-65535, a few over
    out = kinect2_ir(ir, flat)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, np.clip(np.rint(ir), 0, 65535).astype(np.uint16))
    # a bright spot where the lens images the ray of undistorted pixel (495, 405), near a corner
    u, v = 495.0, 405.0
    ray = np.array([[(u - PARAMS.cx) / PARAMS.fx, (v - PARAMS.cy) / PARAMS.fy, 1.0]])
    image, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), PARAMS.K, PARAMS.distortion)
    ud, vd = image.reshape(2)
    raw = np.zeros((H, W), np.float32)
    raw[round(vd) - 1 : round(vd) + 2, round(ud) - 1 : round(ud) + 2] = 60000.0
    assert abs(ud - u) > 5  # the distortion moves it visibly
    spot = np.unravel_index(np.argmax(kinect2_ir(raw, PARAMS)), (H, W))
    assert abs(spot[1] - u) <= 1.5 and abs(spot[0] - v) <= 1.5


def test_buffers_of_the_wrong_shape_are_named():
    with pytest.raises(ValueError, match=r"depth: expected \(424, 512\) float32"):
        kinect2_rgbd(np.zeros((480, 640), np.float32), None, None, PARAMS)
    with pytest.raises(ValueError, match="registered colour"):
        kinect2_rgbd(
            np.zeros((H, W), np.float32), np.zeros((1080, 1920, 4), np.uint8), None, PARAMS
        )


@pytest.mark.skipif("kinect2" not in backends.missing(), reason="libfreenect2 is installed")
def test_without_libfreenect2_nodes_check_and_run_say_what_to_install(tmp_path, capsys):
    graph = write_graph(
        tmp_path,
        "nodes:\n  cam: {type: kinect2}\n  rec: {type: recorder, inputs: {frames: cam/frames}}\n",
    )
    r = rvdslam("run", str(graph), "--out", str(tmp_path / "run"))  # a real process, end to end
    outputs = [(("run",), r.returncode, r.stdout + r.stderr)]
    for args in (["nodes", "kinect2"], ["check", str(REPO / "graphs/live_kinect2.yaml")]):
        code = cli.main(args)  # the same CLI in this process (a process start costs seconds)
        captured = capsys.readouterr()
        outputs.append((args, code, captured.out + captured.err))
    for args, code, out in outputs:
        assert code == 2, (args, out)
        assert "build libfreenect2 (README, section 'Kinect v2')" in out, (args, out)
        assert "pip install pylibfreenect2" in out and "Traceback" not in out
    assert not (tmp_path / "run" / "summary.json").exists()  # nothing ran
