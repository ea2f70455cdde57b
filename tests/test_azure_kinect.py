"""Azure Kinect: Open3D's RGBDImage (what AzureKinectSensor.capture_frame returns) converted,
intrinsics from an intrinsics.txt or params, and the install message without libk4a."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from rvdslam.nodes.drivers import backends
from rvdslam.nodes.drivers.sensor_frames import azure_rgbd, camera_intrinsics
from rvdslam.nodes.lib import tum
from rvdslam.runtime import cli
from tests.conftest import write_graph


def captured(h: int = 720, w: int = 1280) -> o3d.geometry.RGBDImage:
    """An RGBDImage as capture_frame(enable_align_depth_to_color=True) hands it out."""
    rgbd = o3d.geometry.RGBDImage()
    color = np.zeros((h, w, 3), np.uint8)
    color[..., 0] = 200
    depth = np.full((h, w), 1234, np.uint16)
    rgbd.color, rgbd.depth = o3d.geometry.Image(color), o3d.geometry.Image(depth)
    return rgbd


def test_rgbd_image_arrays_are_colour_and_millimetre_depth():
    rgbd = captured()
    color, depth = azure_rgbd(np.asarray(rgbd.color), np.asarray(rgbd.depth))
    assert color.shape == (720, 1280, 3) and tuple(color[0, 0]) == (200, 0, 0)
    assert depth.dtype == np.uint16 and depth[10, 10] == 1234
    with pytest.raises(ValueError, match="aligned to colour"):
        azure_rgbd(np.asarray(rgbd.color), np.zeros((576, 640), np.uint16))  # NFOV, unaligned


class P:
    def __init__(self, intrinsics="", fx=None, fy=None, cx=None, cy=None):
        self.intrinsics, self.fx, self.fy, self.cx, self.cy = intrinsics, fx, fy, cx, cy


def test_intrinsics_come_from_a_calibration_file_or_params(tmp_path):
    path = tmp_path / "intrinsics.txt"
    tum.write_intrinsics(path, 605.1, 604.9, 638.2, 366.7, [0.1, -0.05, 0.0, 0.001, 0.01])
    K, dist = camera_intrinsics(P(str(path)))
    assert K == (605.1, 604.9, 638.2, 366.7)
    np.testing.assert_allclose(dist, [0.1, -0.05, 0.0, 0.001, 0.01])
    K, _ = camera_intrinsics(P(str(path), fx=600.0))
    assert K[0] == 600.0
    assert camera_intrinsics(P(fx=1.0, fy=2.0, cx=3.0, cy=4.0)) == ((1.0, 2.0, 3.0, 4.0), None)
    with pytest.raises(ValueError, match="does not report the calibration"):
        camera_intrinsics(P(fx=600.0))


@pytest.mark.skipif("azure_kinect" not in backends.missing(), reason="libk4a is installed")
def test_without_libk4a_nodes_and_check_say_what_to_install(tmp_path, capsys):
    graph = write_graph(
        tmp_path,
        "nodes:\n  cam: {type: azure_kinect, params: {fx: 600, fy: 600, cx: 640, cy: 360}}\n"
        "  rec: {type: recorder, inputs: {frames: cam/frames}}\n",
    )
    # in this process: a real process and `run` are covered by test_kinect2 (the same path)
    for args in (["nodes", "azure_kinect"], ["check", str(graph)]):
        assert cli.main(args) == 2, args
        captured = capsys.readouterr()
        out = captured.out + captured.err
        assert "Azure Kinect Sensor SDK (libk4a1.4" in out and "Traceback" not in out
