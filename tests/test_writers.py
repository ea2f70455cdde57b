"""Mesh and point-cloud writers: every format loads back with the same counts; atomic, numbered."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np
import open3d as o3d
import pytest
from pydantic import ValidationError

from rvdslam.nodes.lib.messages import Mesh, PointCloud
from rvdslam.nodes.sinks.mesh_writer import MeshWriter
from rvdslam.nodes.sinks.pointcloud_writer import PointCloudWriter
from rvdslam.runtime.node import NodeContext


def sphere_mesh(resolution: int = 20, seq: int = 0) -> Mesh:
    s = o3d.geometry.TriangleMesh.create_sphere(radius=0.3, resolution=resolution)
    s.compute_vertex_normals()
    v = np.asarray(s.vertices, dtype=np.float32)
    colors = ((v - v.min(0)) / (v.max(0) - v.min(0))).astype(np.float32)
    tris = np.asarray(s.triangles, dtype=np.int32)
    normals = np.asarray(s.vertex_normals, dtype=np.float32)
    for a in (v, tris, colors, normals):
        a.flags.writeable = False  # as arrays arrive from the bus
    return Mesh(seq=seq, vertices=v, triangles=tris, colors=colors, normals=normals)


def writer(cls, tmp_path: Path, **params):
    node = cls(context=NodeContext(name="w", out_dir=tmp_path), **params)
    return node


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj"])
def test_open3d_formats_load_back_with_same_counts(tmp_path: Path, suffix: str) -> None:
    mesh = sphere_mesh()
    w = writer(MeshWriter, tmp_path, path=f"mesh{suffix}")
    w.process("mesh", mesh)
    w.finish()
    back = o3d.io.read_triangle_mesh(str(tmp_path / f"mesh{suffix}"))
    if suffix == ".stl":  # STL stores three corners per facet: merge them back
        back.remove_duplicated_vertices()
    assert len(back.vertices) == len(mesh.vertices)
    assert len(back.triangles) == len(mesh.triangles)
    # same surface: the vertex sets coincide (to float precision)
    np.testing.assert_allclose(
        np.sort(np.asarray(back.vertices)[:, 0]), np.sort(mesh.vertices[:, 0]), atol=1e-5
    )
    if suffix == ".ply":  # PLY keeps colours
        np.testing.assert_allclose(np.asarray(back.vertex_colors), mesh.colors, atol=1 / 255)


@pytest.mark.parametrize("suffix", [".vtk", ".vtu"])
def test_vtk_loads_back_in_meshio(tmp_path: Path, suffix: str) -> None:
    mesh = sphere_mesh()
    w = writer(MeshWriter, tmp_path, path=f"mesh{suffix}")
    w.process("mesh", mesh)
    back = meshio.read(tmp_path / f"mesh{suffix}")
    assert len(back.points) == len(mesh.vertices)
    assert len(back.cells_dict["triangle"]) == len(mesh.triangles)
    np.testing.assert_array_equal(back.cells_dict["triangle"], mesh.triangles)
    np.testing.assert_allclose(back.point_data["colors"], mesh.colors, atol=1e-6)


def test_every_rewrites_latest_and_leaves_no_temporary_files(tmp_path: Path) -> None:
    w = writer(MeshWriter, tmp_path, path="mesh.ply")
    for i, res in enumerate([6, 10, 14]):
        w.process("mesh", sphere_mesh(res, seq=i))
        back = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
        assert len(back.triangles) == len(sphere_mesh(res).triangles)
    w.finish()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply"]
    assert w.summary()["files_written"] == 3


def test_only_last_at_finish(tmp_path: Path) -> None:
    w = writer(MeshWriter, tmp_path, path="out/mesh.ply", every=False)
    w.process("mesh", sphere_mesh(6))
    w.process("mesh", sphere_mesh(12))
    assert not (tmp_path / "out" / "mesh.ply").exists()
    w.finish()
    back = o3d.io.read_triangle_mesh(str(tmp_path / "out" / "mesh.ply"))
    assert len(back.triangles) == len(sphere_mesh(12).triangles)
    assert w.summary()["files_written"] == 1


def test_keep_all_writes_numbered_files_and_the_last_to_path(tmp_path: Path) -> None:
    w = writer(MeshWriter, tmp_path, path="mesh.stl", keep_all=True, every=False)
    sizes = [6, 8, 10]
    for res in sizes:
        w.process("mesh", sphere_mesh(res))
    w.finish()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["mesh.stl", "mesh_0001.stl", "mesh_0002.stl", "mesh_0003.stl"]
    for i, res in enumerate(sizes, start=1):
        back = o3d.io.read_triangle_mesh(str(tmp_path / f"mesh_{i:04d}.stl"))
        assert len(back.triangles) == len(sphere_mesh(res).triangles)
    last = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.stl"))
    assert len(last.triangles) == len(sphere_mesh(sizes[-1]).triangles)


def test_unknown_suffix_is_a_param_error() -> None:
    with pytest.raises(ValidationError, match="unsupported file type"):
        MeshWriter(path="mesh.xyz")
    with pytest.raises(ValidationError, match="unsupported file type"):
        PointCloudWriter(path="cloud.stl")


def test_pointcloud_ply_loads_back(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1234, 3)).astype(np.float32)
    pts.flags.writeable = False
    cloud = PointCloud(points=pts, colors=rng.random((1234, 3)).astype(np.float32))
    w = writer(PointCloudWriter, tmp_path, path="cloud.ply")
    w.process("cloud", cloud)
    w.finish()
    back = o3d.io.read_point_cloud(str(tmp_path / "cloud.ply"))
    assert len(back.points) == len(pts)
    np.testing.assert_allclose(np.asarray(back.points), pts, atol=1e-6)
    assert back.has_colors()
    assert w.summary()["points"] == 1234


def test_a_real_run_writes_mesh_vtk_and_cloud(tmp_path: Path, redkitchen: Path) -> None:
    """tum_reader -> depth_range -> ground truth -> tsdf -> writers, over the bus."""
    from tests.conftest import read_summary, rvdslam, write_graph

    graph = write_graph(
        tmp_path,
        f"""
name: mapping-smoke
mode: lossless
nodes:
  camera: {{type: tum_reader, params: {{path: {redkitchen}, stride: 2}}}}
  cut: {{type: depth_range, inputs: {{frames: camera/frames}}, params: {{z_max: 3.0}}}}
  tracker: {{type: "rvdslam.nodes.trackers.ground_truth:GroundTruth",
            inputs: {{frames: cut/frames}}}}
  mapper: {{type: tsdf, inputs: {{frames: tracker/frames}},
           params: {{voxel_size: 0.02, mesh_every_frames: 10, cloud: true}}}}
  mesh: {{type: mesh_writer, inputs: {{mesh: mapper/mesh}}, params: {{path: mesh.ply}}}}
  vtk: {{type: mesh_writer, inputs: {{mesh: mapper/mesh}}, params: {{path: mesh.vtk, every: false}}}}
  cloud: {{type: pointcloud_writer, inputs: {{cloud: mapper/cloud}}}}
""",
    )
    out = tmp_path / "run"
    proc = rvdslam("run", str(graph), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr[-2000:]
    nodes = read_summary(out)["nodes"]
    mapper = nodes["mapper"]["summary"]
    assert mapper["frames_integrated"] == 25 and mapper["meshes_emitted"] == 3  # 10, 20, end
    assert nodes["mesh"]["summary"]["files_written"] == 3
    assert nodes["vtk"]["summary"]["files_written"] == 1
    ply = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    vtk = meshio.read(out / "mesh.vtk")
    assert len(ply.vertices) == len(vtk.points) == mapper["mesh_vertices"] > 10_000
    assert len(ply.triangles) == len(vtk.cells_dict["triangle"]) == mapper["mesh_triangles"]
    assert len(o3d.io.read_point_cloud(str(out / "cloud.ply")).points) > 10_000
