"""The recorder: TUM layout on disk, streaming, BGR at the file boundary, round trip."""

from __future__ import annotations

import json

import cv2
import numpy as np
import open3d as o3d
import pytest

from rvdslam.nodes.drivers.scenario import Scenario, write_scenario
from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.sinks.recorder import Recorder
from rvdslam.runtime.files import WriteError
from rvdslam.runtime.node import NodeContext
from rvdslam.runtime.registry import resolve


def _data_lines(path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]


def test_round_trip_scenario_recorder_reader(tmp_path) -> None:
    source = Scenario(frames=6, spin_rate_dps=10.0, seed=3)
    frames = [m["frames"] for m in source.generate()]
    rec = Recorder(path=str(tmp_path / "rec"))
    for f in frames:
        rec.process("frames", f)
    rec.finish()
    rec.close()
    assert rec.summary()["frames"] == 6 and rec.summary()["gt_frames"] == 6

    reader = TumReader(path=str(tmp_path / "rec"))
    back = [m["frames"] for m in reader.generate()]
    assert len(back) == 6 and reader.summary()["gt_frames"] == 6
    for a, b in zip(frames, back, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)  # depth exact
        np.testing.assert_array_equal(a.color, b.color)  # colour exact (RGB both sides)
        assert b.stamp == pytest.approx(a.stamp, abs=1e-6)
        np.testing.assert_allclose(b.gt_pose, a.gt_pose, atol=1e-8)
        assert (b.fx, b.fy, b.cx, b.cy, b.depth_scale) == (a.fx, a.fy, a.cx, a.cy, a.depth_scale)
    assert reader.rate_hz == pytest.approx(15.0, rel=1e-4)


def test_writes_the_layout_and_flushes_as_it_goes(tmp_path) -> None:
    rec = Recorder(path="out", context=NodeContext(out_dir=tmp_path))  # relative: run folder
    depth = np.arange(12 * 16, dtype=np.uint16).reshape(12, 16) * 300
    color = np.zeros((12, 16, 3), np.uint8)
    color[..., 0] = 255  # pure red in RGB
    for i in range(3):
        f = RGBDFrame(
            seq=i,
            stamp=1.5 + i / 30,
            depth=depth,
            color=color,
            depth_scale=5000.0,
            fx=500.0,
            fy=501.0,
            cx=7.5,
            cy=5.5,
        )
        rec.process("frames", f)
    root = tmp_path / "out"
    rec.finish()  # the writers' last frames are indexed here
    assert len(_data_lines(root / "depth.txt")) == 3 and len(_data_lines(root / "rgb.txt")) == 3
    assert _data_lines(root / "rgb.txt")[0] == "1.500000 rgb/1.500000.png"
    assert not (root / "groundtruth.txt").exists()  # frames carry no gt
    np.testing.assert_array_equal(
        tum.read_intrinsics(root / "intrinsics.txt"), [500, 501, 7.5, 5.5]
    )
    assert tum.read_scale(root / "scale.txt") == 5000.0
    d = cv2.imread(str(root / "depth/1.533333.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and (d == depth).all()
    bgr = cv2.imread(str(root / "rgb/1.500000.png"), cv2.IMREAD_UNCHANGED)
    assert bgr.dtype == np.uint8 and tuple(bgr[0, 0]) == (0, 0, 255)  # BGR on disk
    rec.close()
    assert rec.summary()["bytes"] > 0


def _small(seq: int, stamp: float | None = None) -> RGBDFrame:
    depth = np.full((24, 32), 1000 + seq, np.uint16)
    color = np.full((24, 32, 3), seq % 256, np.uint8)
    stamp = seq / 30 if stamp is None else stamp
    return RGBDFrame(seq=seq, stamp=stamp, depth=depth, color=color, fx=30.0, fy=30.0)


def test_writers_index_frames_in_order_as_they_land(tmp_path) -> None:
    rec = Recorder(path=str(tmp_path), writers=3)
    for i in range(24):
        rec.process("frames", _small(i))
        on_disk = _data_lines(tmp_path / "depth.txt")
        # at most two frames per writer in flight; the rest is indexed and flushed already
        assert i + 1 - 6 <= len(on_disk) <= i + 1
        assert on_disk == [f"{k / 30:.6f} depth/{k / 30:.6f}.png" for k in range(len(on_disk))]
        for line in on_disk:  # an indexed image is on disk, complete
            assert cv2.imread(str(tmp_path / line.split()[1]), cv2.IMREAD_UNCHANGED) is not None
    rec.finish()
    rec.close()
    assert len(_data_lines(tmp_path / "rgb.txt")) == 24
    back = [m["frames"] for m in TumReader(path=str(tmp_path)).generate()]
    assert [int(f.depth[0, 0]) for f in back] == [1000 + k for k in range(24)]
    assert rec.summary()["frames"] == 24 and rec.summary()["frames_missed"] == 0


def test_frames_missing_upstream_are_counted(tmp_path, caplog) -> None:
    rec = Recorder(path=str(tmp_path))
    for seq in (0, 1, 4, 5, 9):  # 2, 3, 6, 7 and 8 were dropped before the recorder
        rec.process("frames", _small(seq))
    with caplog.at_level("WARNING", logger="rvdslam"):
        rec.finish()
    rec.close()
    assert rec.summary()["frames"] == 5 and rec.summary()["frames_missed"] == 5
    assert "5 frame(s) numbered by the source never reached the recorder" in caplog.text


def test_a_failed_write_in_a_writer_names_the_file_and_keeps_the_index_whole(tmp_path) -> None:
    rec = Recorder(path=str(tmp_path), writers=2)
    rec.process("frames", _small(0))
    blocker = tmp_path / "depth" / f"{3 / 30:.6f}.png"
    blocker.mkdir()  # frame 3's depth image cannot be written
    with pytest.raises(WriteError, match=str(blocker)):
        for i in range(1, 8):
            rec.process("frames", _small(i))
        rec.finish()
    rec.close()
    # the index lists exactly frames 0-2, each with its image: nothing half-written
    assert _data_lines(tmp_path / "depth.txt") == [
        f"{k / 30:.6f} depth/{k / 30:.6f}.png" for k in range(3)
    ]
    assert rec.summary()["frames"] == 3


def test_repeated_stamps_get_unique_file_names(tmp_path) -> None:
    rec = Recorder(path=str(tmp_path))
    depth = np.ones((4, 4), np.uint16)
    for i in range(2):
        rec.process("frames", RGBDFrame(seq=i, stamp=0.0, depth=depth, fx=1, fy=1))
    rec.close()
    assert len(list((tmp_path / "depth").iterdir())) == 2


def test_write_scenario_writes_recording_target_and_metadata(tmp_path) -> None:
    assert resolve("recorder") is Recorder
    out = tmp_path / "sc"
    summary = write_scenario(out, {"frames": 3, "spin_rate_dps": 10.0}, progress=False)
    assert summary["recorder"]["frames"] == 3 and summary["frames"] == 3
    mesh = o3d.io.read_triangle_mesh(str(out / "target.ply"))
    s = Scenario(frames=3)
    assert len(mesh.triangles) == len(s.target.triangles)
    np.testing.assert_allclose(
        np.asarray(mesh.vertices), s.target.transformed(s.T_map_body).vertices, atol=1e-5
    )
    meta = json.loads((out / "scenario.json").read_text())
    assert meta["params"]["spin_rate_dps"] == 10.0
    stamps, poses = tum.read_trajectory(out / "groundtruth.txt")
    assert len(stamps) == 3
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)


def test_distortion_survives_a_recording(tmp_path) -> None:
    from rvdslam.nodes.drivers.tum_reader import TumReader
    from rvdslam.nodes.lib.messages import RGBDFrame
    from rvdslam.nodes.sinks.recorder import Recorder
    from rvdslam.runtime.node import NodeContext

    k = np.array([0.1, -0.05, 0.001, 0.002, 0.01])
    rec = Recorder(path="rec", context=NodeContext(out_dir=tmp_path))
    rec.process(
        "frames",
        RGBDFrame(
            depth=np.full((8, 8), 1000, np.uint16),
            color=np.zeros((8, 8, 3), np.uint8),
            fx=5.0,
            fy=5.0,
            cx=4.0,
            cy=4.0,
            distortion=k,
        ),
    )
    rec.finish()
    rec.close()
    frame = next(iter(TumReader(path=str(tmp_path / "rec")).generate()))["frames"]
    np.testing.assert_allclose(frame.distortion, k)


def test_scenario_into_an_existing_recording_refuses_or_replaces_it(tmp_path) -> None:
    from tests.conftest import rvdslam

    out = tmp_path / "rec"
    small = {"width": 64, "height": 48}
    write_scenario(out, {**small, "frames": 5}, progress=False)  # in-process: no start-up cost
    args = ("scenario", "--out", str(out), "--quiet", "--set", "width=64", "--set", "height=48")
    (out / "notes.md").write_text("mine")  # not part of the recording: must survive --force
    res = rvdslam(*args, "--set", "frames=2")
    assert res.returncode == 2 and "already holds a recording" in res.stderr
    assert "--force" in res.stderr
    assert len(list((out / "depth").iterdir())) == 5  # untouched
    res = rvdslam(*args, "--set", "frames=2", "--force")
    assert res.returncode == 0, res.stderr
    assert len(list((out / "depth").iterdir())) == 2 and len(list((out / "rgb").iterdir())) == 2
    assert len(tum.read_index(out / "depth.txt")) == 2
    assert (out / "notes.md").read_text() == "mine"
