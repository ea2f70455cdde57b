"""The rerun_viewer sink: a saved .rrd read back with Rerun's own API (rerun.chunk.RrdReader)."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import rerun as rr
from pydantic import ValidationError

from rvdslam.nodes.lib import se3, tum
from rvdslam.nodes.lib.messages import Mesh, Pose, RGBDFrame
from rvdslam.nodes.sinks.rerun_viewer import RerunViewer
from rvdslam.runtime.messages import Status
from rvdslam.runtime.node import NodeContext
from rvdslam.runtime.registry import resolve
from tests.conftest import REDKITCHEN

DATA = REDKITCHEN
N = 12


def frames(n: int = N) -> list[RGBDFrame]:
    """The first n real frames, with ground truth; the 'raw' images are the unfiltered ones."""
    stamps, gt = tum.read_trajectory(DATA / "groundtruth.txt")
    out = []
    for k in range(n):
        name = f"{stamps[k]:.6f}.png"
        depth = cv2.imread(str(DATA / "depth" / name), cv2.IMREAD_UNCHANGED)
        color = cv2.cvtColor(cv2.imread(str(DATA / "rgb" / name)), cv2.COLOR_BGR2RGB)
        filtered = depth.copy()
        filtered[filtered > 2000] = 0
        out.append(
            RGBDFrame(
                seq=k,
                stamp=float(stamps[k]),
                depth=filtered,
                color=color,
                fx=585.0,
                fy=585.0,
                cx=320.0,
                cy=240.0,
                gt_pose=gt[k],
                raw_depth=depth,
                raw_color=color,
            )
        )
    return out


def rows_per_entity(path: Path, static: bool = False) -> Counter[str]:
    """Number of logged rows of every entity in a recording file (`static`: of its static
    data, else of its timelines)."""
    store = rr.chunk.RrdReader(path).stream().collect()
    rows: Counter[str] = Counter()
    for chunk in store.stream():
        if chunk.is_static == static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def run(tmp_path: Path, **params) -> tuple[RerunViewer, Path]:
    params.setdefault("max_image_hz", 0)  # every image, however fast the test feeds them
    node = RerunViewer(context=NodeContext(name="viewer", out_dir=tmp_path), **params)
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=0.2, resolution=10)
    for f in frames():
        node.process("frames", f)
        node.process(
            "poses",
            Pose(seq=f.seq, stamp=f.stamp, T=f.gt_pose @ np.eye(4), gt_pose=f.gt_pose),
        )
        node.process(
            "status",
            Status(seq=f.seq, stamp=f.stamp, node="tracker", values={"rate_hz": 30.0, "drops": 0}),
        )
        if f.seq % 4 == 3:  # a growing mesh, three times
            node.process(
                "mesh",
                Mesh(
                    seq=f.seq,
                    stamp=f.stamp,
                    vertices=np.asarray(sphere.vertices) * (1 + f.seq / 10),
                    triangles=np.asarray(sphere.triangles),
                    colors=np.full((len(sphere.vertices), 3), 0.5),
                ),
            )
    node.finish()
    node.close()
    return node, tmp_path / "viewer.rrd"


def test_registered_and_all_inputs_optional() -> None:
    assert resolve("rerun_viewer") is RerunViewer
    assert RerunViewer.required() == ()


def test_saved_recording_reads_back(tmp_path: Path) -> None:
    node, path = run(tmp_path)
    assert path.is_file()
    reader = rr.chunk.RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    rows = rows_per_entity(path)
    per_frame = {
        "/world/camera/image/color": N,
        "/world/camera/image/depth": N,
        "/input/color": N,
        "/input/depth": N,
        "/world/camera": N,  # estimated pose
        "/world/trajectory/0": N,  # one piece: N < trajectory_chunk
        "/world/ground_truth": N,  # once per frame although frames and poses both carry it
        "/world/ground_truth_trajectory/0": N,
        "/plots/tracking/ok": N,
        "/plots/rate_hz/tracker": N,
        "/plots/drops/tracker": N,
        "/status": N,  # the status table, rewritten on every status
    }
    for entity, count in per_frame.items():
        assert rows[entity] == count, entity
    assert rows["/world/mesh"] == 3
    assert "/world/camera/image" not in rows  # the frustum: static, once (same intrinsics)
    assert rows_per_entity(path, static=True)["/world/camera/image"] == 1
    assert "/plots/tracking/quality" not in rows  # NaN quality is not plotted
    assert "/plots/latency_ms/tracker" not in rows  # not in these statuses
    assert node.summary() == {
        "mode": "save",
        "target": str(path),
        "frames": N,
        "images": N,
        "poses": N,
        "gt_poses": N,
        "meshes": 3,
    }
    # the static scene set-up
    store = reader.stream().collect()
    static = {c.entity_path for c in store.stream() if c.is_static}
    assert {"/world", "/world/origin", "/plots/rate_hz/tracker"} <= static  # + series names


def test_periodic_flush_on_its_clock_and_the_file_still_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A flush starts every `flush_every_s` of the node's clock (a stream never flushed holds
    every logged image to the end), without waiting for it; and a recording flushed that way
    after every message reads back with every row."""
    clock = [100.0]
    monkeypatch.setattr("rvdslam.nodes.sinks.rerun_viewer.time.monotonic", lambda: clock[0])
    node = RerunViewer(context=NodeContext(name="viewer", out_dir=tmp_path), flush_every_s=1.0)
    started: list[float] = []
    real_flush = node.rec.flush

    def counted(timeout_sec: float = 0.0) -> None:
        started.append(timeout_sec)
        real_flush(timeout_sec=timeout_sec)

    monkeypatch.setattr(node.rec, "flush", counted)
    for k in range(10):  # 0.4 s a message: flushes at 1.2, 2.4, 3.6 s after the start
        clock[0] += 0.4
        node.process("poses", Pose(seq=k, stamp=k / 30, T=se3.make(t=[k / 10, 0.0, 0.0])))
    assert started == [0.0, 0.0, 0.0]  # started, not waited for
    monkeypatch.setattr(node.rec, "flush", real_flush)
    node.finish()
    node.close()

    flushed = tmp_path / "every"
    node = RerunViewer(context=NodeContext(name="viewer", out_dir=flushed), flush_every_s=1e-9)
    for k in range(40):
        clock[0] += 1.0
        node.process("poses", Pose(seq=k, stamp=k / 30, T=se3.make(t=[k / 10, 0.0, 0.0])))
    node.finish()
    node.close()
    assert rows_per_entity(flushed / "viewer.rrd")["/world/camera"] == 40


def test_logged_values_survive(tmp_path: Path) -> None:
    _, path = run(tmp_path)
    store = rr.chunk.RrdReader(path).stream().collect()
    by_entity = {}
    for chunk in store.stream():
        by_entity.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    cam = by_entity["/world/camera"][0]
    frames_col = cam.column("frame").to_numpy()
    np.testing.assert_array_equal(np.sort(frames_col), np.arange(N))
    last = int(np.argmax(frames_col))
    _, gt = tum.read_trajectory(DATA / "groundtruth.txt")
    t = np.array(cam.column("Transform3D:translation")[last].as_py()).reshape(-1)
    np.testing.assert_allclose(t, gt[N - 1][:3, 3], atol=1e-5)  # float32 in the file
    strip = by_entity["/world/trajectory/0"][0]
    lens = [len(s[0]) for s in strip.column("LineStrips3D:strips").to_pylist()]
    assert sorted(lens) == list(range(1, N + 1))  # the trajectory grows by one per pose


def test_status_shows_at_the_newest_frame_as_a_table(tmp_path: Path) -> None:
    """Telemetry is stamped with the wall clock: it is logged at the newest frame seen, so
    the plots and the table line up with the images, and the table has a row per node."""
    node = RerunViewer(context=NodeContext(out_dir=tmp_path))
    wall = 1.8e9  # seconds since 1970, as telemetry stamps its statuses
    node.process("poses", Pose(seq=7, stamp=0.5))
    node.process(
        "status",
        Status(
            seq=0,
            stamp=wall,
            node="camera",
            state="running",
            values={"type": "TumReader", "rate_hz": 15.0, "in": 0},
        ),
    )
    node.process("poses", Pose(seq=8, stamp=0.6))
    node.process("poses", Pose(seq=6, stamp=0.4))  # late: does not move "now" back
    node.process(
        "status",
        Status(
            seq=0,
            stamp=wall + 1,
            node="tracker",
            state="error",
            values={"rate_hz": 14.5, "error": "lost | track"},
        ),
    )
    node.finish()
    node.close()
    store = rr.chunk.RrdReader(tmp_path / "viewer.rrd").stream().collect()
    frames_at, stamps_at, tables = {}, {}, []
    for chunk in store.stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        frames_at.setdefault(chunk.entity_path, []).extend(batch.column("frame").to_pylist())
        stamps_at.setdefault(chunk.entity_path, []).extend(
            t.total_seconds() for t in batch.column("stamp").to_pylist()
        )
        if chunk.entity_path == "/status":
            tables += [t[0] for t in batch.column("TextDocument:text").to_pylist()]
    assert frames_at["/plots/rate_hz/camera"] == [7]
    assert frames_at["/plots/rate_hz/tracker"] == [8]
    assert stamps_at["/plots/rate_hz/tracker"] == pytest.approx([0.6])
    lines = tables[-1].splitlines()
    assert len(lines) == 2 + 2  # heading, rule, camera, tracker (in arrival order)
    assert lines[2].startswith("| camera | TumReader | running | 0 |")
    assert "15.0" in lines[2] and "14.5" in lines[3] and "lost / track" in lines[3]


def test_ground_truth_once_per_frame_in_any_order(tmp_path: Path) -> None:
    node = RerunViewer(context=NodeContext(out_dir=tmp_path), images=False)
    fs = frames(4)
    # the frames run ahead of the poses, as they do through a tracker
    for f in fs[:2]:
        node.process("frames", f)
    for k, f in enumerate(fs):
        node.process("poses", Pose(seq=f.seq, stamp=f.stamp, T=f.gt_pose, gt_pose=f.gt_pose))
        if k + 2 < len(fs):
            node.process("frames", fs[k + 2])
    node.finish()
    node.close()
    assert node.summary()["gt_poses"] == 4
    assert rows_per_entity(tmp_path / "viewer.rrd")["/world/ground_truth"] == 4


def test_image_every_thins_images_only(tmp_path: Path) -> None:
    node, path = run(tmp_path, image_every=3)
    rows = rows_per_entity(path)
    assert rows["/world/camera/image/depth"] == N // 3
    assert rows["/world/camera"] == N
    assert node.summary()["images"] == N // 3


def test_reset_clears_the_trajectory(tmp_path: Path) -> None:
    node = RerunViewer(context=NodeContext(out_dir=tmp_path))
    node.reset()  # before anything was logged: nothing to clear, nothing opened
    for k in range(3):
        node.process("poses", Pose(seq=k, stamp=k / 30))
    node.reset()
    node.process("poses", Pose(seq=3, stamp=0.1))
    node.finish()
    node.close()
    store = rr.chunk.RrdReader(tmp_path / "viewer.rrd").stream().collect()
    lengths, clears = [], 0
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/world/trajectory" and "Clear:is_recursive" in batch.schema.names:
            clears += chunk.num_rows
        elif chunk.entity_path == "/world/trajectory/0":
            col = batch.column("LineStrips3D:strips").to_pylist()
            lengths += [len(s[0]) for s in col if s]
    assert sorted(lengths) == [1, 1, 2, 3]  # after the reset the strip starts again
    assert clears == 1


def test_jpeg_colour_is_smaller_and_still_one_per_frame(tmp_path: Path) -> None:
    _, raw = run(tmp_path / "raw")
    _, jpeg = run(tmp_path / "jpeg", jpeg_quality=80)
    assert rows_per_entity(jpeg)["/world/camera/image/color"] == N
    assert jpeg.stat().st_size < 0.8 * raw.stat().st_size


def test_serve_mode_gives_a_url(tmp_path: Path) -> None:
    port = free_port()
    node = RerunViewer(context=NodeContext(out_dir=tmp_path), mode="serve", port=port)
    node.process("poses", Pose(seq=0, stamp=0.0))
    node.finish()
    node.close()
    assert str(port) in node.summary()["target"] and node.summary()["poses"] == 1
    assert not (tmp_path / "viewer.rrd").exists()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_blueprint_in_the_file_lays_out_the_views(tmp_path: Path) -> None:
    node = RerunViewer(context=NodeContext(out_dir=tmp_path))
    node.close()
    assert not (tmp_path / "viewer.rrd").exists()  # nothing opened before the first message
    node.finish()  # an empty run still leaves its (empty) recording
    node.close()
    reader = rr.chunk.RrdReader(tmp_path / "viewer.rrd")
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]).collect().stream():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            name = batch.column("ViewBlueprint:display_name").to_pylist()[0][0]
            views[name] = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
    assert views == {
        "scene": "3D",  # the thesis's visualisation window
        "status": "TextDocument",  # its main window: the nodes' table, images, plots
        "colour (raw)": "2D",
        "depth (raw)": "2D",
        "colour": "2D",
        "depth": "2D",
        "rates": "TimeSeries",
        "queues and drops": "TimeSeries",
        "latency": "TimeSeries",
        "tracking": "TimeSeries",
    }


def test_unknown_mode_is_rejected() -> None:
    with pytest.raises(ValidationError, match="mode"):
        RerunViewer(mode="window")


def test_trajectory_is_logged_in_bounded_pieces(tmp_path: Path) -> None:
    """Each pose logs at most `trajectory_chunk` points (not the whole trajectory), and the
    pieces' last states join into the whole path, in order."""
    n, chunk = 95, 20
    node = RerunViewer(context=NodeContext(out_dir=tmp_path), trajectory_chunk=chunk)
    xs = np.linspace(0.0, 1.0, n)
    for k in range(n):
        node.process("poses", Pose(seq=k, stamp=k / 30, T=se3.make(t=[xs[k], 0.0, 0.0])))
    node.finish()
    node.close()
    store = rr.chunk.RrdReader(tmp_path / "viewer.rrd").stream().collect()
    pieces: dict[str, list[list]] = {}
    for c in store.stream():
        if c.entity_path.startswith("/world/trajectory/") and not c.is_static:
            batch = c.to_record_batch()
            order = np.argsort(batch.column("frame").to_numpy())
            strips = batch.column("LineStrips3D:strips").to_pylist()
            pieces.setdefault(c.entity_path, []).extend(strips[i][0] for i in order)
    logged = [len(s) for rows in pieces.values() for s in rows]
    assert len(logged) == n and max(logged) <= chunk  # bounded per pose
    assert sum(logged) < n * (chunk + 1) // 2 + n  # linear in n (it was n (n + 1) / 2)
    joined = [p[0] for k in range(len(pieces)) for p in pieces[f"/world/trajectory/{k}"][-1]]
    # consecutive pieces share their joint: drop the repeats to get the path once
    path = [x for i, x in enumerate(joined) if i == 0 or x != joined[i - 1]]
    np.testing.assert_allclose(path, xs, atol=1e-6)


KEEPS_PANDAS_OUT = """
import sys
import numpy as np
from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.nodes.sinks.rerun_viewer import RerunViewer
from rvdslam.runtime.messages import Status
from rvdslam.runtime.node import NodeContext
from pathlib import Path
node = RerunViewer(context=NodeContext(name="viewer", out_dir=Path(sys.argv[1])), jpeg_quality=80)
depth = np.full((48, 64), 1000, np.uint16)
color = np.zeros((48, 64, 3), np.uint8)
node.process("frames", RGBDFrame(seq=0, depth=depth, color=color, fx=50.0, fy=50.0))
node.process("poses", Pose(seq=0, gt_pose=np.eye(4)))
node.process("status", Status(seq=0, node="tracker", values={"rate_hz": 3.0}))
node.close()
print("PANDAS", "pandas" in sys.modules)
import pyarrow as pa
print("LATER", pa.table({"a": [1, 2]}).to_pandas().shape)
"""


def test_logging_imports_no_pandas_and_pandas_still_works_after(tmp_path: Path) -> None:
    """pyarrow imported pandas (43 MB) for Rerun's conversions; the viewer keeps it out."""
    out = subprocess.run(
        [sys.executable, "-c", KEEPS_PANDAS_OUT, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "PANDAS False" in out.stdout and "LATER (2, 1)" in out.stdout, out.stdout
    assert rows_per_entity(tmp_path / "viewer.rrd")["/world/camera/image/color"] == 1
