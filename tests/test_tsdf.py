"""TSDF volume and `tsdf` mapper: meshes lie on known surfaces, raycasts match, node behaviour.

Figures measured when these tests were written (5 mm voxels, 4^3 blocks):
- box rendered from 16 poses: mesh vertices to the box surface median 0.2 mm, p95 1.2 mm;
- the box raycast at integrated poses: depth signed bias 0.9-1.4 mm, absolute median
  1.8-2.9 mm (Open3D uncorrected: up to 5 mm bias, 3.8-6.6 mm absolute);
- redkitchen-50 (every 2nd frame) with its ground truth at 10 mm: 106k vertices, raycast vs
  the frame's own depth absolute median 9 mm (KinectFusion ground truth, Kinect v1 noise);
- scenario, every 7.5 deg of a revolution, box-filtered, gt poses: mesh to target median
  1.0 mm, p95 5 mm.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

from rvdslam.nodes.lib import metrics, se3
from rvdslam.nodes.lib.messages import Mesh, PointCloud, Pose, PosedFrame, RGBDFrame
from rvdslam.nodes.lib.tsdf_volume import TsdfVolume
from rvdslam.nodes.mappers.keyframe_tsdf import KeyframeTsdf
from rvdslam.nodes.mappers.tsdf import Tsdf
from rvdslam.runtime.memory import MALLOC_TRIM, release_freed_memory
from tests.test_memory import rss_mb

W, H = 512, 424
FX, FY, CX, CY = 366.2, 366.2, 259.7, 202.2
INTR = (FX, FY, CX, CY)


# --- a known scene: a box rendered from known poses ----------------------------------------
def look_at(eye: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
    """T_map_camera of an optical camera at `eye` looking at `target` (y down-ish)."""
    target = np.zeros(3) if target is None else target
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return se3.make(np.stack([x, np.cross(z, x), z], axis=1), eye)


class BoxScene:
    """A 40 x 30 x 50 cm box at the origin, rendered exactly (no noise) through pixel centres."""

    def __init__(self) -> None:
        box = o3d.geometry.TriangleMesh.create_box(0.4, 0.3, 0.5)
        box.translate(-box.get_center())
        self.V = np.asarray(box.vertices, dtype=np.float32)
        self.F = np.asarray(box.triangles, dtype=np.uint32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3c.Tensor(self.V), o3c.Tensor(self.F))
        u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
        # ((u - cx) / fx, (v - cy) / fy, 1): t_hit is the z depth, as camera.backproject
        self.dirs = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1).reshape(-1, 3)

    def depth(self, T: np.ndarray) -> np.ndarray:
        rays = np.empty((len(self.dirs), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = self.dirs @ T[:3, :3].T.astype(np.float32)
        t = self.scene.cast_rays(o3c.Tensor(rays))["t_hit"].numpy().reshape(H, W)
        t[~np.isfinite(t)] = 0.0
        return np.rint(t * 1000.0).astype(np.uint16)


def box_poses(n: int = 16) -> list[np.ndarray]:
    """Around the box at 1.2 m, alternately above and below it, so every face is seen."""
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [
        look_at(np.array([1.2 * np.cos(a), 0.6 * (-1) ** i, 1.2 * np.sin(a)]))
        for i, a in enumerate(angles)
    ]


@pytest.fixture(scope="module")
def box_scene() -> tuple[BoxScene, list[np.ndarray], list[np.ndarray]]:
    scene = BoxScene()
    poses = box_poses()
    return scene, poses, [scene.depth(T) for T in poses]


@pytest.fixture(scope="module")
def box_volume(box_scene) -> TsdfVolume:
    _, poses, depths = box_scene
    vol = TsdfVolume(voxel_size=0.005, color=False)
    for T, d in zip(poses, depths, strict=True):
        vol.integrate(d, None, INTR, T, 1000.0)
    return vol


def test_box_mesh_lies_on_the_box(box_scene, box_volume: TsdfVolume) -> None:
    scene, _, _ = box_scene
    mesh = box_volume.extract_mesh()
    assert mesh.colors is None  # depth-only volume
    assert mesh.triangles.dtype == np.int32 and mesh.triangles.max() < len(mesh.vertices)
    d = metrics.surface_distances(mesh.vertices, scene.V, scene.F)
    assert np.median(d) < 0.001  # measured 0.2 mm
    assert np.percentile(d, 95) < 0.003  # measured 1.2 mm
    r = metrics.reconstruction(mesh.vertices, mesh.triangles, scene.V, scene.F, 0.003)
    assert r.completeness > 0.95  # every face seen
    assert r.precision > 0.97


def test_raycast_matches_the_rendered_depth(box_scene, box_volume: TsdfVolume) -> None:
    """The model rendered at an integrated pose equals that frame's depth (no half-voxel bias)."""
    scene, poses, depths = box_scene
    for k in (0, 3, 9):
        rc = box_volume.raycast(poses[k], INTR, W, H, all_blocks=True, vertex=True, normal=True)
        truth = depths[k] / 1000.0
        ok = (truth > 0) & (rc.depth > 0)
        assert ok.sum() / (truth > 0).sum() > 0.97  # surface found almost everywhere
        err = (rc.depth - truth)[ok]
        assert abs(np.median(err)) < 0.0016  # measured 0.9-1.4 mm
        assert np.median(np.abs(err)) < 0.0035  # measured 1.8-2.9 mm
        # Open3D's own lookup, without the half-voxel correction, is worse (-3.8, -1.8, +5.1
        # mm signed); should a release fix it, this fails and the correction must go
        T = poses[k].copy()
        T[:3, 3] -= 0.5 * box_volume.voxel_size
        raw = box_volume.raycast(T, INTR, W, H, all_blocks=True).depth
        ok_raw = (truth > 0) & (raw > 0)
        assert np.median(np.abs(raw - truth)[ok_raw]) > np.median(np.abs(err)) + 0.001
        # vertex map: camera-frame points, z = depth; normals unit, camera frame
        np.testing.assert_allclose(rc.vertex[ok][:, 2], rc.depth[ok], atol=1e-5)
        n_world = rc.normal[ok] @ poses[k][:3, :3].T
        assert np.median(np.abs(n_world).max(axis=1)) > 0.99  # box faces are axis-aligned
    # default: the blocks of the last integration, enough for the last pose
    last = box_volume.raycast(poses[-1], INTR, W, H)
    truth = depths[-1] / 1000.0
    assert ((last.depth > 0) & (truth > 0)).sum() / (truth > 0).sum() > 0.97


def test_open3d_is_quiet_only_inside_a_raycast(box_scene, box_volume: TsdfVolume) -> None:
    """The level is lowered around Open3D's ray cast and restored, even by overlapping threads."""
    import threading

    from rvdslam.nodes.lib.o3d_verbosity import errors_only

    poses = box_scene[1]
    level = o3d.utility.VerbosityLevel.Warning
    o3d.utility.set_verbosity_level(level)
    box_volume.raycast(poses[0], INTR, W, H)
    assert o3d.utility.get_verbosity_level() == level
    inside, release = threading.Event(), threading.Event()

    def hold() -> None:
        with errors_only():
            inside.set()
            release.wait(10)

    t = threading.Thread(target=hold)
    t.start()
    inside.wait(10)
    with errors_only():
        assert o3d.utility.get_verbosity_level() == o3d.utility.VerbosityLevel.Error
    assert o3d.utility.get_verbosity_level() == o3d.utility.VerbosityLevel.Error  # t inside
    release.set()
    t.join()
    assert o3d.utility.get_verbosity_level() == level


def test_raycast_of_any_image_size_finishes_and_crops(box_scene, box_volume: TsdfVolume) -> None:
    # Open3D can hang on sizes that are not multiples of 8; the volume pads and crops
    _, poses, _ = box_scene
    full = box_volume.raycast(poses[3], INTR, W, H, all_blocks=True).depth
    odd = box_volume.raycast(poses[3], INTR, W - 5, H - 3, all_blocks=True).depth
    assert odd.shape == (H - 3, W - 5)
    np.testing.assert_allclose(odd, full[: H - 3, : W - 5], atol=1e-6)


def test_empty_volume_gives_empty_results() -> None:
    vol = TsdfVolume(voxel_size=0.01)
    assert vol.active_blocks == 0
    assert vol.extract_mesh().vertices.shape == (0, 3)
    assert vol.extract_point_cloud().points.shape == (0, 3)
    assert (vol.raycast(np.eye(4), INTR, W, H).depth == 0).all()


def test_memory_grows_with_the_surface_not_with_frames(box_scene) -> None:
    scene, poses, depths = box_scene
    vol = TsdfVolume(voxel_size=0.005, block_count=16, color=False)  # tiny: must grow
    vol.integrate(depths[0], None, INTR, poses[0], 1000.0)
    first = vol.active_blocks
    for _ in range(9):
        vol.integrate(depths[0], None, INTR, poses[0], 1000.0)
    assert vol.active_blocks == first > 16  # the same view adds nothing
    assert vol.capacity_blocks >= first
    vol.integrate(depths[8], None, INTR, poses[8], 1000.0)
    assert vol.active_blocks > first  # a new side of the box does
    assert vol.memory_bytes == vol.active_blocks * 4**3 * 8
    vol.reset()
    assert vol.active_blocks == 0 and vol.frames_integrated == 0


def voxels(vol: TsdfVolume) -> dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]]:
    """Each allocated block's TSDF and weight, by block coordinate."""
    hashmap = vol.grid.hashmap()
    active = hashmap.active_buf_indices().to(o3c.int64)
    keys = hashmap.key_tensor()[active].numpy()
    tsdf, weight = (vol.grid.attribute(a)[active].numpy() for a in ("tsdf", "weight"))
    return {tuple(k): (t, w) for k, t, w in zip(keys, tsdf, weight, strict=True)}


def test_the_map_grows_only_when_its_new_blocks_do_not_fit(box_scene) -> None:
    """Views fused again allocate nothing, so they must not grow a map that has room for
    their blocks (Open3D grows when size plus the keys passed exceeds the capacity); and a
    map that did not grow holds what a roomy one holds, voxel for voxel."""
    _, poses, depths = box_scene
    views = (0, 1, 0, 1, 0)
    roomy = TsdfVolume(voxel_size=0.005, block_count=20_000, color=False)
    for i in views:
        roomy.integrate(depths[i], None, INTR, poses[i], 1000.0)
    tight = TsdfVolume(voxel_size=0.005, block_count=roomy.active_blocks + 8, color=False)
    capacity = tight.capacity_blocks
    for i in views:
        blocks = tight.integrate(depths[i], None, INTR, poses[i], 1000.0)
        assert tight.active_blocks + blocks > capacity or i == 0  # what grew it before
    assert tight.capacity_blocks == capacity
    a, b = voxels(tight), voxels(roomy)
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k][0], b[k][0]) and np.array_equal(a[k][1], b[k][1]) for k in a)


@pytest.mark.skipif(MALLOC_TRIM is None, reason="the C library has no malloc_trim")
def test_release_frees_the_voxels_and_keeps_the_figures(box_scene) -> None:
    """What a finished node does in `close`: the room for 10,000 blocks of 8^3 voxels with
    colour (61 MB, the default graph's tracker) goes back to the system; the summary's
    figures stay; `reset` makes the volume usable again."""
    _, poses, depths = box_scene
    vol = TsdfVolume(voxel_size=0.005, block_resolution=8, block_count=10_000)
    vol.integrate(depths[0], None, INTR, poses[0], 1000.0)
    blocks, memory = vol.active_blocks, vol.memory_bytes
    before = rss_mb()
    vol.release()
    release_freed_memory()
    assert before - rss_mb() > 40, "release returned less than 40 of the 61 MB"
    assert (vol.active_blocks, vol.memory_bytes) == (blocks, memory) and blocks > 0
    vol.reset()
    assert vol.active_blocks == 0
    vol.integrate(depths[0], None, INTR, poses[0], 1000.0)
    assert vol.active_blocks == blocks


def test_node_keeps_its_figures_after_close(box_scene) -> None:
    _, poses, depths = box_scene
    node = Tsdf(voxel_size=0.01)
    for i in range(6):
        node.process("frames", posed(depths[i], poses[i], i))
    assert node.finish()
    before = node.summary()
    node.close()
    assert node.summary() == before and before["active_blocks"] > 0


# --- real frames with ground truth ---------------------------------------------------------
@pytest.fixture(scope="module")
def kitchen_frames() -> list[RGBDFrame]:
    from rvdslam.nodes.drivers.tum_reader import TumReader
    from tests.conftest import REDKITCHEN

    if not REDKITCHEN.exists():
        pytest.skip(f"real data not found at {REDKITCHEN}")
    return [e["frames"] for e in TumReader(path=str(REDKITCHEN), stride=2).generate()]


def test_redkitchen_with_ground_truth_gives_a_sane_mesh(kitchen_frames) -> None:
    vol = TsdfVolume(voxel_size=0.01, depth_max=4.0)
    for f in kitchen_frames:
        vol.integrate(f.depth, f.color, (f.fx, f.fy, f.cx, f.cy), f.gt_pose, f.depth_scale)
    mesh = vol.extract_mesh()
    assert 80_000 < len(mesh.vertices) < 140_000  # measured 106k
    assert 1.6 * len(mesh.vertices) < len(mesh.triangles) < 2.2 * len(mesh.vertices)
    # the extent of the room corner seen, in metres (1st / 99th percentiles of the vertices)
    lo, hi = np.percentile(mesh.vertices, [1, 99], axis=0)
    np.testing.assert_allclose(lo, [-2.62, -1.59, 1.46], atol=0.1)
    np.testing.assert_allclose(hi, [-0.27, 0.38, 3.28], atol=0.1)
    assert mesh.colors is not None and mesh.colors.min() >= 0 and mesh.colors.max() <= 1
    assert 0.2 < mesh.colors.mean() < 0.8
    # the model rendered at the last pose reproduces that frame's depth
    f = kitchen_frames[-1]
    rc = vol.raycast(f.gt_pose, (f.fx, f.fy, f.cx, f.cy), f.width, f.height, color=True)
    d = f.depth_m()
    ok = (d > 0) & (rc.depth > 0)
    assert ok.sum() / (d > 0).sum() > 0.85
    assert np.median(np.abs(rc.depth[ok] - d[ok])) < 0.015  # measured 9 mm
    assert rc.color is not None and rc.color.shape == (f.height, f.width, 3)


def test_volume_matches_the_raw_open3d_calls(kitchen_frames) -> None:
    """The wrapper fuses exactly what the bare VoxelBlockGrid calls fuse."""
    vol = TsdfVolume(voxel_size=0.02, color=False, depth_max=4.0)
    raw = TsdfVolume(voxel_size=0.02, color=False).grid
    K = o3c.Tensor(kitchen_frames[0].K)
    for f in kitchen_frames[:8]:
        vol.integrate(f.depth, None, (f.fx, f.fy, f.cx, f.cy), f.gt_pose, f.depth_scale)
        d = o3d.t.geometry.Image(o3c.Tensor(f.depth))
        E = o3c.Tensor(np.linalg.inv(f.gt_pose))
        blocks = raw.compute_unique_block_coordinates(d, K, E, 1000.0, 4.0, 4.0)
        raw.integrate(blocks, d, K, E, 1000.0, 4.0, 4.0)
    assert vol.active_blocks == raw.hashmap().size()
    ours, theirs = vol.extract_mesh(), raw.extract_triangle_mesh(3.0)
    assert len(ours.vertices) == theirs.vertex.positions.shape[0]
    assert len(ours.triangles) == theirs.triangle.indices.shape[0]


def with_pose(frame: RGBDFrame, T: np.ndarray) -> PosedFrame:
    fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(RGBDFrame)}
    return PosedFrame(**fields, pose=T)


# --- the node ------------------------------------------------------------------------------
def posed(depth: np.ndarray, T: np.ndarray, seq: int, ok: bool = True) -> PosedFrame:
    color = np.full((H, W, 3), (200, 100, 50), np.uint8)
    return PosedFrame(
        seq=seq, stamp=seq / 15, depth=depth, color=color, fx=FX, fy=FY, cx=CX, cy=CY,
        pose=T, tracking_ok=ok,
    )  # fmt: skip


def test_node_integrates_skips_lost_frames_and_emits_meshes(box_scene) -> None:
    _, poses, depths = box_scene
    node = Tsdf(voxel_size=0.01, mesh_every_frames=4, cloud=True)
    emitted = []
    for i, (T, d) in enumerate(zip(poses[:10], depths[:10], strict=True)):
        out = node.process("frames", posed(d, T, i, ok=i not in (2, 7)))
        emitted += list(out or [])
    # 8 integrated frames, meshes after the 4th and 8th integrated
    assert [port for port, _ in emitted] == ["mesh", "cloud", "mesh", "cloud"]
    assert node.summary()["frames_skipped"] == 2
    assert node.summary()["frames_integrated"] == 8
    assert node.finish() is None  # the last mesh already holds every frame
    mesh = emitted[2][1]
    assert isinstance(mesh, Mesh) and mesh.seq == 9 and len(mesh.triangles) > 1000
    assert mesh.colors is not None
    np.testing.assert_allclose(
        mesh.colors.mean(axis=0), [200 / 255, 100 / 255, 50 / 255], atol=0.02
    )
    cloud = emitted[3][1]
    assert isinstance(cloud, PointCloud) and len(cloud.points) > 500
    # one more frame: finish emits the final mesh
    node.process("frames", posed(depths[10], poses[10], 10))
    final = dict(node.finish())
    assert set(final) == {"mesh", "cloud"} and len(final["mesh"].vertices) >= len(mesh.vertices)
    s = node.summary()
    assert s["meshes_emitted"] == 3 and s["active_blocks"] > 0 and s["voxel_memory_mb"] > 0
    # reset clears the map
    node.reset()
    assert node.volume.active_blocks == 0 and node.summary()["frames_integrated"] == 0
    assert node.finish() is None


def test_node_mesh_only_at_the_end_by_default_and_depth_only(box_scene) -> None:
    _, poses, depths = box_scene
    node = Tsdf(voxel_size=0.01, color=False)
    for i in range(5):
        assert node.process("frames", posed(depths[i], poses[i], i)) is None
    final = dict(node.finish())
    assert set(final) == {"mesh"} and final["mesh"].colors is None
    assert final["mesh"].stamp == pytest.approx(4 / 15)


def test_node_accepts_frames_from_a_tracker(box_scene) -> None:
    """A PosedFrame built the way the tracker base builds it (every RGBDFrame field copied)."""
    _, poses, depths = box_scene
    frame = RGBDFrame(seq=0, depth=depths[0], fx=FX, fy=FY, cx=CX, cy=CY)
    node = Tsdf(voxel_size=0.01)
    node.process("frames", with_pose(frame, poses[0]))  # no colour: depth only
    assert node.volume.active_blocks > 0


# --- the rendered scenario -----------------------------------------------------------------
def test_scenario_mesh_lies_on_the_target_and_the_box_filter_cuts_the_lab() -> None:
    scenario = pytest.importorskip("rvdslam.nodes.drivers.scenario")
    from rvdslam.nodes.filters.box_filter import BoxFilter

    source = scenario.Scenario(frames=2700)  # one revolution at 2 deg/s, 15 Hz
    box = BoxFilter(v_max=380)  # thesis values, but the rendered floor shows from row 405
    target = source.target_in_map()
    V, F = np.asarray(target.vertices), np.asarray(target.triangles)
    node = Tsdf(voxel_size=0.005)
    for i in range(0, 2700, 56):  # every 7.5 deg
        f = box.process("frames", source.frame(i))["frames"]
        node.process("frames", with_pose(f, f.gt_pose))
    mesh = dict(node.finish())["mesh"]
    r = metrics.reconstruction(mesh.vertices, mesh.triangles, V, F, tolerance_m=0.005)
    print(
        f"scenario mesh to target: median {r.accuracy_median_m * 1000:.2f} mm, "
        f"p95 {r.accuracy_p95_m * 1000:.2f} mm, completeness {r.completeness:.3f}"
    )
    assert r.accuracy_median_m < 0.002  # measured 1.0 mm
    assert r.accuracy_p95_m < 0.008  # measured 5 mm
    d = metrics.surface_distances(mesh.vertices, V, F)
    assert np.mean(d > 0.02) < 0.002  # nothing of the lab in the model

    # noise-free frames with labels: no background pixel survives the filter
    clean = scenario.Scenario(frames=2700, noise=False)
    for i in (0, 675, 1350, 2025):
        f = clean.frame(i, labels=True)
        out = box.process("frames", f)["frames"]
        assert ((out.depth > 0) & (clean.last_labels == 2)).sum() == 0
        target_px = (f.depth > 0) & (clean.last_labels == 1)
        assert (out.depth[target_px] > 0).mean() > 0.98  # and the target stays


def test_volume_defaults_are_the_node_params() -> None:
    """TsdfVolume() and TsdfVolume.from_params(VolumeParams()) are the same volume."""
    from rvdslam.nodes.lib.tsdf_volume import VolumeParams

    a, b = TsdfVolume(), TsdfVolume.from_params(VolumeParams())
    for name in ("voxel_size", "block_resolution", "block_count", "trunc", "depth_max"):
        assert getattr(a, name) == getattr(b, name)
    assert (a.weight_threshold, a.color) == (b.weight_threshold, b.color)


def test_keyframe_mapper_keeps_its_key_frames_compressed_and_lossless(box_scene) -> None:
    """The stored key frames are PNG: a rebuild at corrected poses gives the very mesh a fresh
    mapper fuses from the original images at those poses."""
    _, poses, depths = box_scene
    frames = [posed(depths[i], poses[i], i) for i in range(4)]
    mapper = KeyframeTsdf(voxel_size=0.01)
    for f in frames:
        mapper.process("keyframes", f)
    for f in frames:
        stored = mapper.keyframes[f.seq]
        raw = f.depth.nbytes + f.color.nbytes
        assert len(stored.payload) < raw / 4  # the box's frames: x10-20 measured
        back = stored.frame()
        np.testing.assert_array_equal(back.depth, f.depth)
        np.testing.assert_array_equal(back.color, f.color)
        np.testing.assert_array_equal(back.pose, f.pose)
    shift = se3.make(t=[0.0, 0.01, 0.0])
    for f in frames:
        mapper.process("poses", Pose(seq=f.seq, T=shift @ f.pose))
    rebuilt = dict(mapper.finish())["mesh"]
    fresh = Tsdf(voxel_size=0.01)
    for f in frames:
        fresh.process("frames", f.replace(pose=shift @ f.pose))
    expected = dict(fresh.finish())["mesh"]
    assert mapper.rebuilds == 1

    def rows(m: Mesh) -> np.ndarray:  # Open3D's parallel hash map orders the vertices freely
        table = np.hstack([m.vertices, m.colors])
        return table[np.lexsort(table.T[::-1])]

    np.testing.assert_array_equal(rows(rebuilt), rows(expected))
