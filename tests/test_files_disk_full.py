"""A full disk: every writer names the file, keeps the previous one, and never leaves half a file.

The disk is a small tmpfs made by the test (root is needed to mount it).
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from rvdslam.nodes.lib.messages import Mesh, Pose
from rvdslam.nodes.sinks.mesh_writer import MeshWriter, read_back_counts
from rvdslam.nodes.sinks.trajectory_writer import TrajectoryWriter
from rvdslam.runtime.files import WriteError
from rvdslam.runtime.node import NodeContext
from tests.conftest import REPO, read_summary, rvdslam, write_graph


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 64 KiB tmpfs, unmounted afterwards."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def sphere(resolution: int) -> Mesh:
    s = o3d.geometry.TriangleMesh.create_sphere(radius=0.3, resolution=resolution)
    return Mesh(
        seq=resolution,
        vertices=np.asarray(s.vertices, dtype=np.float32),
        triangles=np.asarray(s.triangles, dtype=np.int32),
    )


def test_mesh_on_a_full_disk_is_an_error_and_the_previous_mesh_stays(tiny_disk: Path) -> None:
    w = MeshWriter(context=NodeContext(name="mesh", out_dir=tiny_disk), path="mesh.ply")
    small, big = sphere(8), sphere(60)  # ~3 KB fits; ~0.6 MB does not
    w.process("mesh", small)
    assert read_back_counts(tiny_disk / "mesh.ply") == (len(small.vertices), len(small.triangles))
    with pytest.raises(WriteError, match=r"mesh\.ply: .*the disk is full") as err:
        w.process("mesh", big)
    assert str(err.value).startswith(str(tiny_disk / "mesh.ply"))
    # the complete small mesh is still in place, and no partial file is left behind
    assert read_back_counts(tiny_disk / "mesh.ply") == (len(small.vertices), len(small.triangles))
    assert sorted(p.name for p in tiny_disk.iterdir()) == ["mesh.ply"]


def test_trajectory_on_a_full_disk_names_the_file(tiny_disk: Path) -> None:
    w = TrajectoryWriter(context=NodeContext(name="traj", out_dir=tiny_disk))
    with pytest.raises(WriteError, match=r"trajectory\.txt: write failed .*the disk is full"):
        for i in range(5000):  # ~100 bytes a line: 500 KB > 64 KiB
            w.process("poses", Pose(seq=i, stamp=i / 30, T=np.eye(4)))
    w.close()


def test_a_run_whose_writer_hits_a_full_disk_fails_and_still_writes_its_summary(
    tmp_path: Path, tiny_disk: Path
) -> None:
    graph = write_graph(
        tmp_path,
        "name: diskfull\nnodes:\n"
        '  cam: {type: "tests.nodes:FrameSource", params: {count: 2000, width: 32, height: 24}}\n'
        '  relay: {type: "tests.nodes:Relay", inputs: {frames: cam/frames}}\n'
        "  traj: {type: trajectory_writer, inputs: {poses: relay/poses},"
        f" params: {{path: {tiny_disk / 'trajectory.txt'}}}}}\n",
    )
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = rvdslam("run", str(graph), "--out", str(out), env=env)
    assert res.returncode == 1, res.stderr
    assert "trajectory.txt: write failed" in res.stderr and "disk is full" in res.stderr
    # the traceback once (the log), then one line in the outcome that points at it
    assert res.stderr.count("rvdslam.runtime.files.WriteError: ") == 1
    assert "failure: node 'traj' failed: (details above and in run.log)" in res.stderr
    summary = read_summary(out)
    assert summary["status"] == "failed"
    assert any("trajectory.txt: write failed" in f["message"] for f in summary["failures"])
