"""The realsense node's real code path: recordings written by librealsense itself.

Each recording is made inside the test with the SDK's `software_device` and `recorder`, from
frames the test makes with known intrinsics, distortion and stamps, then played back by the
node through `enable_device_from_file` - the same pipeline a live camera uses.
pyrealsense2 is a dev dependency: these tests fail, rather than skip, without it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from rvdslam.nodes.drivers import realsense_synth as synth
from rvdslam.nodes.drivers.realsense import RealSense
from rvdslam.nodes.drivers.realsense_synth import Camera, Frame
from rvdslam.nodes.lib.tum import RecordingError
from rvdslam.runtime import cli
from tests.conftest import REPO, rvdslam, write_graph

W, H, FPS, N = 64, 48, 30, 12
T0_MS = 5000.0
DEPTH_K = (50.0, 51.0, 32.5, 23.5)
COLOR_K = (60.0, 61.0, 31.0, 24.0)
COEFFS = [0.1, -0.05, 0.001, 0.002, 0.01]


def images(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (a tilted plane near 1.5 m), colour and IR of frame n, all different per frame."""
    v, u = np.mgrid[0:H, 0:W]
    depth = (1500 + 3 * u + n).astype(np.uint16)
    color = np.dstack([(u * 4 + n) % 256, (v * 5) % 256, np.full_like(u, n * 7)]).astype(np.uint8)
    ir = ((u + v + 11 * n) % 256).astype(np.uint8)
    return depth, color, ir


def stamp_ms(n: int) -> float:
    return T0_MS + n * 1000.0 / FPS


def write_recording(path: Path, frames: int = N, paced: bool = False) -> Path:
    """A .db3 recording of a software device with depth, IR and colour streams."""
    shots = [Frame(*images(n), stamp_ms=stamp_ms(n)) for n in range(frames)]
    return synth.write_recording(
        path,
        shots,
        Camera(DEPTH_K, COEFFS),
        Camera(COLOR_K, COEFFS),
        size=(W, H),
        fps=FPS,
        ir=True,
        serial="000123",
        paced=paced,
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    return write_recording(tmp_path_factory.mktemp("rs") / "take.db3")


def play(path: Path, **params) -> tuple[RealSense, list]:
    node = RealSense(path=str(path), realtime_playback=False, **params)
    try:
        frames = [e["frames"] for e in node.generate()]
    finally:
        node.close()
    return node, frames


def test_playback_returns_every_frame_as_written(recording):
    node, frames = play(recording, ir=True, align="none")
    assert len(frames) == N and node.unmatched == 0
    for n, f in enumerate(frames):
        depth, color, ir = images(n)
        np.testing.assert_array_equal(f.depth, depth)
        np.testing.assert_array_equal(f.color, color)
        np.testing.assert_array_equal(f.ir, ir)
        assert f.stamp == pytest.approx(stamp_ms(n) / 1000.0, abs=1e-6)
        assert f.seq == n
    f = frames[0]
    np.testing.assert_allclose((f.fx, f.fy, f.cx, f.cy), DEPTH_K, rtol=1e-6)  # float32 in SDK
    np.testing.assert_allclose(f.distortion, COEFFS, rtol=1e-6)
    assert f.depth_scale == pytest.approx(1000.0, rel=1e-6)
    assert node.device == {"name": "rvdslam software camera", "serial_number": "000123"}
    assert node.rate_hz == FPS


def test_depth_aligned_to_colour_takes_the_colour_intrinsics(recording):
    _, frames = play(recording, align="depth_to_color", frames=3)
    assert len(frames) == 3
    f = frames[1]
    np.testing.assert_allclose((f.fx, f.fy, f.cx, f.cy), COLOR_K, rtol=1e-6)
    np.testing.assert_array_equal(f.color, images(1)[1])
    valid = f.depth > 0
    assert valid.mean() > 0.5  # a plane at 1.5 m seen by a slightly longer lens
    # the plane rises 3 mm per depth pixel; resampled by the focal ratio onto the colour grid
    assert f.depth[valid].min() >= 1500 and f.depth[valid].max() <= 1500 + 3 * W + 1


def test_colour_registered_to_depth_keeps_depth_and_ir_untouched(recording):
    _, frames = play(recording, ir=True, align="color_to_depth", frames=2)
    depth, _, ir = images(1)
    np.testing.assert_array_equal(frames[1].depth, depth)
    np.testing.assert_array_equal(frames[1].ir, ir)
    assert (frames[1].fx, frames[1].fy) == pytest.approx(DEPTH_K[:2])
    assert frames[1].color.shape == (H, W, 3)


def test_realtime_playback_is_paced_at_the_recorded_rate(tmp_path):
    path = write_recording(tmp_path / "paced.db3", frames=10, paced=True)
    node = RealSense(path=str(path), realtime_playback=True, color=False)
    t0 = time.monotonic()
    frames = [e["frames"] for e in node.generate()]
    took = time.monotonic() - t0
    node.close()
    span = 9 / FPS
    assert len(frames) >= 3  # real time drops frames a loaded machine takes too long for
    # a lower bound only (a loaded machine makes it longer, never shorter): unpaced playback
    # of the same file took under 0.03 s here
    assert took >= 0.8 * span, f"played {len(frames)} frames in {took:.3f} s, recorded {span:.3f} s"


def test_missing_and_truncated_recordings_are_named(tmp_path, recording):
    with pytest.raises(RecordingError, match="not found"):
        RealSense(path=str(tmp_path / "none.db3"))
    cut = tmp_path / "cut.db3"
    cut.write_bytes(recording.read_bytes()[:20000])
    with pytest.raises(RecordingError, match=r"cut\.db3: cannot play RealSense recording"):
        RealSense(path=str(cut))


def test_stream_missing_from_recording_is_named(tmp_path):
    shot = Frame(images(0)[0], stamp_ms=T0_MS)
    path = synth.write_recording(
        tmp_path / "depth_only.db3", [shot], Camera(DEPTH_K), size=(W, H), fps=FPS
    )
    with pytest.raises(RecordingError, match="no color stream .*set color: false"):
        RealSense(path=str(path))
    _, frames = play(path, color=False)
    assert len(frames) == 1 and frames[0].color is None


def test_ir_with_depth_aligned_to_colour_is_refused():
    with pytest.raises(ValueError, match="align: color_to_depth"):
        RealSense.Params(ir=True, align="depth_to_color")


def test_graph_records_a_recording_and_reports_a_bad_one(tmp_path, recording):
    graph = write_graph(
        tmp_path,
        f"""
name: rs-replay
nodes:
  camera: {{type: realsense, params: {{path: "{recording}", realtime_playback: false}}}}
  rec: {{type: recorder, inputs: {{frames: camera/frames}}, params: {{path: rec}}}}
""",
    )
    out = tmp_path / "run"
    r = rvdslam("run", str(graph), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert len((out / "rec" / "depth.txt").read_text().splitlines()) == 2 + N
    bad = write_graph(
        tmp_path,
        f"""
nodes:
  camera: {{type: realsense, params: {{path: "{tmp_path / "gone.db3"}"}}}}
  rec: {{type: recorder, inputs: {{frames: camera/frames}}}}
""",
        "bad.yaml",
    )
    assert cli.main(["check", str(REPO / "graphs/live_realsense.yaml")]) == 0
    r = rvdslam("run", str(bad), "--out", str(tmp_path / "bad"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "gone.db3: RealSense recording not found" in r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
