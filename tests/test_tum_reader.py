"""The TUM reader on real frames, its pairing and selection, and every bad input it names."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from rvdslam.nodes.drivers.tum_reader import BadFrameError, RecordingError, TumReader
from rvdslam.nodes.lib import tum
from rvdslam.runtime.registry import resolve
from tests.conftest import REDKITCHEN

DATA = REDKITCHEN


def _copy(tmp_path: Path, n: int = 6) -> Path:
    """The first `n` frames of redkitchen-50 in a writable folder."""
    out = tmp_path / "rk"
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        lines = (DATA / name).read_text().splitlines(keepends=True)
        (out / name).write_text("".join(lines[: 2 + n]))
    for name in ("intrinsics.txt", "scale.txt"):
        shutil.copy(DATA / name, out / name)
    for kind in ("rgb", "depth"):
        for f in tum.read_index(out / f"{kind}.txt").files:
            shutil.copy(DATA / f, out / f)
    return out


def _read(**params) -> tuple[TumReader, list]:
    r = TumReader(**params)
    return r, [m["frames"] for m in r.generate()]


def test_reads_all_50_real_frames_with_ground_truth() -> None:
    assert resolve("tum_reader") is TumReader
    r, frames = _read(path=str(DATA))
    assert len(frames) == 50 and r.summary()["read"] == 50 and r.summary()["gt_frames"] == 50
    f = frames[0]
    assert (f.width, f.height, f.fx, f.fy, f.cx, f.cy, f.depth_scale) == (
        640,
        480,
        585.0,
        585.0,
        320.0,
        240.0,
        1000.0,
    )
    assert (
        f.depth.dtype == np.uint16 and f.color.dtype == np.uint8 and f.color.shape == (480, 640, 3)
    )
    bgr = cv2.imread(str(DATA / "rgb" / "5.000000.png"))
    np.testing.assert_array_equal(f.color, bgr[..., ::-1])  # RGB in the message
    stamps, poses = tum.read_trajectory(DATA / "groundtruth.txt")
    np.testing.assert_allclose(frames[17].gt_pose, poses[17])
    assert [x.stamp for x in frames] == pytest.approx(stamps)
    assert r.rate_hz == pytest.approx(30.0, rel=1e-3) and r.paced is False
    assert 0.5 < frames[10].depth_m()[frames[10].depth > 0].mean() < 4.0


def test_modes_selection_and_pairing(tmp_path) -> None:
    r, frames = _read(path=str(DATA), start=5, stop=25, stride=5, mode="virtual_camera")
    assert [f.seq for f in frames] == [0, 1, 2, 3] and len(frames) == 4
    assert frames[0].stamp == pytest.approx(5 + 5 / 30, abs=1e-6)
    assert r.paced is True and r.rate_hz == pytest.approx(6.0, rel=1e-3)  # recorded rate / stride

    # colour stamps 12 ms late: paired within max_gap_s, not within 5 ms; by line always
    rk = _copy(tmp_path, 6)
    lines = (rk / "rgb.txt").read_text().splitlines()
    shifted = [
        ln if ln.startswith("#") else f"{float(ln.split()[0]) + 0.012:.6f} {ln.split()[1]}"
        for ln in lines
    ]
    (rk / "rgb.txt").write_text("\n".join(shifted) + "\n")
    assert len(_read(path=str(rk), max_gap_s=0.02)[1]) == 6
    with pytest.raises(RecordingError, match="no depth/colour pairs within max_gap_s=0.005"):
        TumReader(path=str(rk), max_gap_s=0.005)
    r, frames = _read(path=str(rk), pairing="line", max_gap_s=0.005)
    assert len(frames) == 6 and all(f.gt_pose is not None for f in frames)
    # depth only
    r, frames = _read(path=str(rk), color=False)
    assert len(frames) == 6 and frames[0].color is None


def test_params_replace_missing_intrinsics_and_scale(tmp_path) -> None:
    rk = _copy(tmp_path, 3)
    (rk / "intrinsics.txt").unlink()
    (rk / "scale.txt").unlink()
    with pytest.raises(RecordingError, match=r"intrinsics.txt: missing, and no params fx, fy"):
        TumReader(path=str(rk))
    with pytest.raises(RecordingError, match=r"scale.txt: missing, and no depth_scale param"):
        TumReader(path=str(rk), fx=500, fy=500, cx=319.5, cy=239.5)
    r, frames = _read(path=str(rk), fx=500, fy=501, cx=319.5, cy=239.5, depth_scale=5000)
    assert (frames[0].fx, frames[0].fy, frames[0].depth_scale) == (500, 501, 5000)
    # a param overrides the file
    r, frames = _read(path=str(DATA), fx=600.0, stop=1)
    assert (frames[0].fx, frames[0].fy) == (600.0, 585.0)


def _edit(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda rk: shutil.rmtree(rk), r"rk: recording folder not found"),
        (lambda rk: (rk / "depth.txt").unlink(), r"depth.txt: missing file"),
        (lambda rk: (rk / "rgb.txt").write_bytes(b"\xff\xfe\x00garbage"), r"rgb.txt: unreadable"),
        (lambda rk: (rk / "rgb.txt").write_text("# nothing\n"), r"rgb.txt: empty index"),
        (
            lambda rk: _edit(rk / "depth.txt", 4, "4.9 depth/5.033333.png"),
            r"depth.txt:4: timestamp 4.9 out of order \(line 3 has 5.000000\)",
        ),
        (
            lambda rk: _edit(rk / "rgb.txt", 5, "5.033333 rgb/5.066667.png"),
            r"rgb.txt:5: timestamp 5.033333 repeated",
        ),
        (
            lambda rk: _edit(rk / "depth.txt", 3, "abc depth/5.000000.png"),
            r"depth.txt:3: 'abc' is not a number",
        ),
        (
            lambda rk: _edit(rk / "depth.txt", 4, "nan depth/5.033333.png"),
            r"depth.txt:4: 'nan' is not a finite number",
        ),
        (
            lambda rk: _edit(rk / "rgb.txt", 3, "5.000000 ../../../../etc/passwd"),
            r"rgb.txt:3: file '../../../../etc/passwd' points outside the recording",
        ),
        (
            lambda rk: _edit(rk / "depth.txt", 3, "5.000000 /etc/passwd"),
            r"depth.txt:3: file '/etc/passwd' points outside the recording",
        ),
        (lambda rk: _edit(rk / "depth.txt", 3, "5.000000"), r"depth.txt:3: expected 'timestamp"),
        (
            lambda rk: (rk / "depth" / "5.066667.png").unlink(),
            r"depth.txt:5: depth/5.066667.png: missing file",
        ),
        (
            lambda rk: (rk / "intrinsics.txt").write_text("585 585\n"),
            r"intrinsics.txt:1: expected 'fx fy cx cy'",
        ),
        (lambda rk: (rk / "scale.txt").write_text("# x\nmm\n"), r"scale.txt:2: 'mm' is not a"),
        (lambda rk: (rk / "scale.txt").write_text("inf\n"), r"scale.txt:1: 'inf' is not a finite"),
        (
            lambda rk: (rk / "groundtruth.txt").write_text("5.0 1 2 3\n"),
            r"groundtruth.txt:1: expected 8 numbers",
        ),
        (
            lambda rk: _edit(rk / "groundtruth.txt", 4, "5.033333 nan 0 0 0 0 0 1"),
            r"groundtruth.txt:4: 'nan' is not a finite number",
        ),
        (
            lambda rk: _edit(rk / "groundtruth.txt", 4, "5.033333 0 0 inf 0 0 0 1"),
            r"groundtruth.txt:4: 'inf' is not a finite number",
        ),
        (
            lambda rk: _edit(rk / "groundtruth.txt", 4, "5.033333 0 0 0 0 0 0 0"),
            r"groundtruth.txt:4: zero quaternion",
        ),
        (
            lambda rk: _edit(rk / "groundtruth.txt", 4, "5.000000 0 0 0 0 0 0 1"),
            r"groundtruth.txt:4: timestamp 5.000000 repeated \(line 3",
        ),
        (lambda rk: (rk / "groundtruth.txt").write_text(""), r"groundtruth.txt: no poses"),
    ],
    ids=[
        "folder",
        "index",
        "unreadable",
        "empty",
        "order",
        "repeated",
        "stamp",
        "nan-stamp",
        "traversal",
        "absolute",
        "line",
        "png-missing",
        "intrinsics",
        "scale",
        "scale-inf",
        "gt",
        "gt-nan",
        "gt-inf",
        "gt-zero-quaternion",
        "gt-repeated",
        "gt-empty",
    ],
)
def test_bad_recording_is_named_before_anything_runs(tmp_path, damage, message) -> None:
    rk = _copy(tmp_path, 6)
    damage(rk)
    with pytest.raises(RecordingError, match=message):
        TumReader(path=str(rk))


def _corrupt(p: Path) -> None:
    p.write_bytes(p.read_bytes()[:300])  # a truncated PNG


def _garbage(p: Path) -> None:
    p.write_bytes(b"\x89PNG not really")


def _small_depth(p: Path) -> None:
    cv2.imwrite(str(p), np.ones((240, 320), np.uint16))


def _8bit_depth(p: Path) -> None:
    cv2.imwrite(str(p), np.ones((480, 640), np.uint8))


def _16bit_color(p: Path) -> None:
    cv2.imwrite(str(p), np.ones((480, 640, 3), np.uint16))


@pytest.mark.parametrize(
    ("kind", "damage", "message"),
    [
        ("depth", _corrupt, r"depth.txt:6: depth/5.100000.png: corrupt or not an image"),
        ("rgb", _garbage, r"rgb.txt:6: rgb/5.100000.png: corrupt or not an image"),
        (
            "depth",
            _small_depth,
            r"depth.txt:6: depth/5.100000.png: image is 320x240, expected 640x480",
        ),
        ("depth", _8bit_depth, r"depth/5.100000.png: depth must be 16-bit, 1 channel; got 8-bit"),
        ("rgb", _16bit_color, r"rgb/5.100000.png: colour must be 8-bit.*got 16-bit, 3 channel"),
        ("depth", lambda p: p.write_bytes(b""), r"depth/5.100000.png: corrupt or not an image"),
    ],
    ids=["truncated", "garbage", "size", "depth-bits", "colour-bits", "empty-file"],
)
def test_bad_frame_stops_with_its_name_or_is_skipped(tmp_path, kind, damage, message) -> None:
    rk = _copy(tmp_path, 6)
    damage(rk / kind / "5.100000.png")  # the 4th frame: line 6 of the index
    reader = TumReader(path=str(rk))
    got = []
    with pytest.raises(BadFrameError, match=message):
        for m in reader.generate():
            got.append(m["frames"])
    assert len(got) == 3  # the frames before it were emitted (and written downstream)
    r, frames = _read(path=str(rk), on_bad_frame="skip")
    assert len(frames) == 5
    s = r.summary()
    assert s["skipped"] == 1 and s["read"] == 5 and "5.100000.png" in s["skipped_reasons"][0]


def test_skip_mode_also_skips_missing_images(tmp_path) -> None:
    rk = _copy(tmp_path, 6)
    (rk / "rgb" / "5.000000.png").unlink()
    (rk / "depth" / "5.166667.png").unlink()
    r, frames = _read(path=str(rk), on_bad_frame="skip")
    assert len(frames) == 4 and r.summary()["skipped"] == 2
    assert frames[0].stamp == pytest.approx(5.033333)


def test_selection_that_selects_nothing(tmp_path) -> None:
    with pytest.raises(RecordingError, match="select no frame of 50"):
        TumReader(path=str(DATA), start=60)


def test_shipped_recording_reads_back_with_consistent_ground_truth() -> None:
    import open3d as o3d

    from rvdslam.nodes.lib import camera

    root = Path(__file__).resolve().parents[1] / "recordings" / "scenario-arc"
    r, frames = _read(path=str(root))
    assert len(frames) == 60 and r.summary()["gt_frames"] == 60
    assert r.rate_hz == pytest.approx(15.0, rel=1e-4)
    np.testing.assert_allclose(frames[0].gt_pose, np.eye(4), atol=1e-9)
    assert (frames[0].width, frames[0].height, frames[0].fx) == (512, 424, 366.2)
    mesh = o3d.t.geometry.TriangleMesh.from_legacy(
        o3d.io.read_triangle_mesh(str(root / "target.ply"))
    )
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    for f in (frames[0], frames[59]):
        p = camera.backproject(f.depth_m(), f.fx, f.fy, f.cx, f.cy)
        p = p[(p[:, 2] < 2.3) & (p[:, 1] < 0.6)]  # the target's depth range, above the floor
        d = scene.compute_distance(
            o3d.core.Tensor(camera.transform(f.gt_pose, p), o3d.core.float32)
        )
        assert len(p) > 8000 and np.median(d.numpy()) < 3e-3


def test_rate_hz_makes_the_recording_a_faster_sensor_with_its_ground_truth() -> None:
    recorded, frames = _read(path=str(DATA), stop=10)
    faster, fast = _read(path=str(DATA), stop=10, rate_hz=60.0, mode="virtual_camera")
    assert faster.rate_hz == 60.0 and faster.summary()["recorded_rate_hz"] == recorded.rate_hz
    # the stamps are those of a 60 Hz camera from the same first stamp, the images and the
    # ground truth of each frame unchanged
    t0 = frames[0].stamp
    assert [f.stamp for f in fast] == pytest.approx([t0 + (f.stamp - t0) / 2 for f in frames])
    assert np.diff([f.stamp for f in fast]) == pytest.approx(np.full(9, 1 / 60), rel=1e-3)
    for a, b in zip(frames, fast, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.gt_pose, b.gt_pose)
    with pytest.raises(ValueError, match="rate_hz"):
        TumReader(path=str(DATA), rate_hz=0)


def _run_graph(tmp_path: Path, mode: str, reader_mode: str, stop: int, extra: str = "") -> dict:
    """Run tum_reader -> recorder through the runtime (`rvdslam run`) and return summary.json;
    `extra`: more params, written after `stop` (the run folder is named by them too)."""
    import json
    import subprocess
    import sys

    graph = tmp_path / f"{reader_mode}.yaml"
    graph.write_text(
        f"name: {reader_mode.replace('_', '-')}\nmode: {mode}\nnodes:\n"
        f"  camera: {{type: tum_reader, params: {{path: '{DATA}', mode: {reader_mode}, "
        f"stop: {stop}{extra}}}}}\n"
        "  rec: {type: recorder, inputs: {frames: camera/frames}, params: {path: rec}}\n"
    )
    out = tmp_path / f"run-{reader_mode}{extra.replace(': ', '-').replace(', ', '_')}"
    exe = Path(sys.executable).parent / "rvdslam"
    proc = subprocess.run(
        [str(exe), "run", str(graph), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


def test_file_reader_loses_nothing_and_virtual_camera_keeps_the_recorded_rate(tmp_path) -> None:
    s = _run_graph(tmp_path, "lossless", "file_reader", 30)
    cam, rec = s["nodes"]["camera"], s["nodes"]["rec"]
    assert cam["out"] == 30 and rec["in"] == 30 and rec["drops"] == 0
    assert rec["summary"]["frames"] == 30 and rec["summary"]["gt_frames"] == 30

    s = _run_graph(tmp_path, "realtime", "virtual_camera", 30)
    cam, rec = s["nodes"]["camera"], s["nodes"]["rec"]
    assert cam["out"] == 30 and cam["summary"]["rate_hz"] == pytest.approx(30.0, rel=1e-3)
    # paced at the recorded 30 Hz: 30 frames cannot leave in less than 29 / 30 s
    assert cam["last_at"] - cam["first_at"] >= 29 / 30 * 0.95
    # every frame is either received or counted as dropped, never silently lost
    link = rec["links"]["frames"]
    assert link["received"] + link["dropped"] == 30 and rec["in"] == link["received"]

    # the 30 Hz recording as a 60 Hz camera: the runtime paces by the stamps, 1/60 s apart
    s = _run_graph(tmp_path, "realtime", "virtual_camera", 30, ", rate_hz: 60")
    cam = s["nodes"]["camera"]
    assert cam["out"] == 30 and cam["summary"]["rate_hz"] == 60
    # the clock starts at frame 1 (no upper bound: a loaded machine runs late, not early)
    assert cam["last_at"] - cam["first_at"] - cam["primed_s"] >= 28 / 60 * 0.95
    stamps = tum.read_index(tmp_path / "run-virtual_camera_rate_hz-60/rec/depth.txt").stamps
    # the first frame primes and the last is never overwritten: both reach the recorder
    assert stamps[-1] - stamps[0] == pytest.approx(29 / 60, rel=1e-3)


def test_a_tum_benchmark_folder_needs_no_intrinsics_or_scale(tmp_path) -> None:
    rk = _copy(tmp_path, 4)
    seq = rk.rename(tmp_path / "rgbd_dataset_freiburg2_desk")
    (seq / "intrinsics.txt").unlink()
    (seq / "scale.txt").unlink()
    r, frames = _read(path=str(seq))
    f = frames[0]
    assert (f.fx, f.fy, f.cx, f.cy, f.depth_scale) == (520.9, 521.0, 325.1, 249.7, 5000)
    assert f.distortion is not None and f.distortion[0] == pytest.approx(0.2312)
    s = r.summary()
    assert s["camera"] == "tum_fr2"
    assert "no scale.txt: depth 5000 units per metre" in s["notes"][0]
    # a param still wins over the preset
    assert _read(path=str(seq), fx=600.0, stop=1)[1][0].fx == 600.0


def test_camera_presets_by_name_and_the_error_that_lists_them(tmp_path) -> None:
    rk = _copy(tmp_path, 3)
    (rk / "intrinsics.txt").unlink()
    (rk / "scale.txt").unlink()
    with pytest.raises(RecordingError, match=r"camera: one of tum_fr1, tum_fr2, tum_fr3"):
        TumReader(path=str(rk))
    for camera, expected in (
        ("7scenes", (585.0, 585.0, 320.0, 240.0, 1000)),
        ("kinect_v2", (366.2, 366.2, 259.7, 202.2, 1000)),
        ("icl_nuim", (481.2, 480.0, 319.5, 239.5, 5000)),
        ("tum_fr3", (535.4, 539.2, 320.1, 247.6, 5000)),
    ):
        f = _read(path=str(rk), camera=camera, stop=1)[1][0]
        assert (f.fx, f.fy, f.cx, f.cy, f.depth_scale) == expected, camera
    with pytest.raises(ValueError, match="camera"):
        TumReader(path=str(rk), camera="tum_fr4")


def test_a_wrong_depth_scale_is_named_on_the_first_frame(tmp_path, caplog) -> None:
    r, _ = _read(path=str(DATA), depth_scale=100.0, stop=2)  # 10x too far: 10-40 m
    (note,) = r.summary()["notes"]
    assert "of the valid depth of frame 0 lies outside 0.15-12 m" in note
    assert "is depth_scale right (TUM benchmark: 5000" in note
    assert "depth_scale 100" in caplog.text
    assert _read(path=str(DATA), stop=2)[0].summary()["notes"] == []  # the right scale: quiet
