"""The synthetic scenario: ground truth, geometry, determinism, sensor effects, lighting."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.lib import camera, se3
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.registry import resolve


def _distances(mesh_v: np.ndarray, mesh_t: np.ndarray, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh_v.astype(np.float32), mesh_t.astype(np.uint32))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def _split_points(s: Scenario, i: int) -> tuple[RGBDFrame, np.ndarray, np.ndarray]:
    """Frame i and its target / background pixels back-projected into the camera frame."""
    f = s.frame(i, labels=True)
    z = f.depth_m()
    pts = [
        camera.backproject(np.where(s.last_labels == k, z, 0), f.fx, f.fy, f.cx, f.cy)
        for k in (1, 2)
    ]
    return f, pts[0], pts[1]


@pytest.fixture(scope="module")
def clean() -> Scenario:
    return Scenario(noise=False, spin_rate_dps=10.0, frames=60)


def test_registered_and_counts_frames() -> None:
    assert resolve("scenario") is Scenario
    assert Scenario().n_frames == 2700  # 360 deg at 2 deg/s and 15 Hz
    assert Scenario(duration_deg=30).n_frames == 225
    assert Scenario(frames=7).n_frames == 7
    s = Scenario(rate_hz=30)
    assert s.rate_hz == 30 and s.n_frames == 5400


def test_gt_starts_at_identity_and_follows_the_spin(clean: Scenario) -> None:
    np.testing.assert_allclose(clean.gt_pose(0), np.eye(4), atol=1e-12)
    for i in (1, 15, 59):
        f = clean.frame(i)
        assert f.stamp == pytest.approx(i / 15.0)
        # the camera's apparent rotation is the spin angle, about the spin axis
        assert np.rad2deg(se3.rotation_angle(f.gt_pose)) == pytest.approx(10.0 * i / 15.0)
        axis = Rotation.from_matrix(f.gt_pose[:3, :3]).as_rotvec()
        spin_axis = clean.T_map_body[:3, 2]  # body z in the map frame
        assert abs(np.dot(axis / np.linalg.norm(axis), spin_axis)) == pytest.approx(1.0)
        # the spin centre (bus centre) stays where it is in the camera frame
        centre_map = clean.T_map_body[:3, 3]
        np.testing.assert_allclose(
            camera.transform(se3.inv(f.gt_pose), centre_map[None]), [[0.0, 0.0, 2.0]], atol=1e-9
        )
    # frames are emitted as RGBDFrame with Kinect v2 intrinsics
    f = next(iter(Scenario(frames=1, noise=False).generate()))["frames"]
    assert isinstance(f, RGBDFrame)
    assert (f.width, f.height, f.fx, f.fy, f.cx, f.cy) == (512, 424, 366.2, 366.2, 259.7, 202.2)
    assert f.depth.dtype == np.uint16 and f.color.shape == (424, 512, 3)


def test_backprojected_depth_lands_on_target_and_background(clean: Scenario) -> None:
    target = clean.target.transformed(clean.T_map_body)  # target.ply: the mesh in the map frame
    bg = clean.background
    for i in (0, 30, 59):
        f, p_target, p_bg = _split_points(clean, i)
        assert len(p_target) > 8000 and len(p_bg) > 150_000
        d = _distances(target.vertices, target.triangles, camera.transform(f.gt_pose, p_target))
        med, p95 = np.median(d), np.percentile(d, 95)
        print(f"frame {i}: target {len(d)} px, median {med * 1e3:.3f} mm, p95 {p95 * 1e3:.3f} mm")
        assert med < 0.3e-3 and p95 < 0.6e-3 and d.max() < 1e-3  # 1 mm depth quantisation
        # the background is static in the camera frame (= the world of the lab)
        db = _distances(bg.vertices, bg.triangles, p_bg)
        assert np.median(db) < 0.1e-3 and np.percentile(db, 95) < 0.5e-3
        # ... and it is not on the target
        far = _distances(target.vertices, target.triangles, camera.transform(f.gt_pose, p_bg))
        assert np.percentile(far, 5) > 0.2


def test_noisy_depth_stays_near_the_target() -> None:
    s = Scenario(noise=True, spin_rate_dps=10.0, frames=10, seed=1)
    target = s.target.transformed(s.T_map_body)
    f, p_target, _ = _split_points(s, 5)
    d = _distances(target.vertices, target.triangles, camera.transform(f.gt_pose, p_target))
    print(f"noisy: median {np.median(d) * 1e3:.2f} mm, p95 {np.percentile(d, 95) * 1e3:.2f} mm")
    assert 0.5e-3 < np.median(d) < 3e-3  # Kinect v2 at 2 m: about 1.5-2 mm axial sigma
    assert np.percentile(d, 95) < 20e-3


def test_kinect_effects() -> None:
    a = Scenario(noise=False, frames=5)
    b = Scenario(noise=True, frames=5, seed=2)
    fa, fb = a.frame(3, labels=True), b.frame(3)
    lab = a.last_labels
    za, zb = fa.depth_m(), fb.depth_m()
    both = (za > 0) & (zb > 0)
    err = zb - za
    # noise grows with range: the wall (3.6 m) is noisier than the target (about 2 m)
    wall = both & (lab == 2) & (np.abs(za - 3.6) < 0.05)
    tgt = both & (lab == 1)
    assert np.std(err[wall]) > 2 * np.std(err[tgt & (np.abs(err) < 0.03)])
    # invalid pixels: the black cloth loses many, the target few
    assert (zb[lab == 2] == 0).mean() > 0.2
    assert (zb[lab == 1] == 0).mean() < 0.15
    # mixed pixels at depth edges: depths between target and wall where the clean image has none
    between = (zb > 2.6) & (zb < 3.3) & (za > 3.3)
    assert between.sum() > 50
    # and the clean render has no hole on the target
    assert (za[lab == 1] > 0).all()


def test_deterministic_for_a_seed() -> None:
    a, b, c = Scenario(frames=20, seed=5), Scenario(frames=20, seed=5), Scenario(frames=20, seed=6)
    fa = a.frame(11)
    b.frame(3)  # order does not matter
    fb = b.frame(11)
    np.testing.assert_array_equal(fa.depth, fb.depth)
    np.testing.assert_array_equal(fa.color, fb.color)
    assert (fa.depth != c.frame(11).depth).mean() > 0.1


def test_lighting_presets_differ() -> None:
    frames = {
        name: Scenario(lighting=name, noise=False, frames=1).frame(0, labels=True)
        for name in ("lab", "sun_behind", "sun_left", "earth_albedo")
    }
    lab = Scenario(noise=False, frames=1)
    lab.frame(0, labels=True)
    on_target = lab.last_labels == 1
    sat = {k: (f.color[on_target] >= 250).mean() for k, f in frames.items()}
    assert sat["sun_left"] > 0.1 and sat["sun_left"] > 4 * sat["lab"]  # over-exposed
    albedo = frames["earth_albedo"].color[on_target].astype(float).mean(0)
    assert albedo[2] > albedo[0]  # bluish earth light
    # depth does not depend on the lighting
    np.testing.assert_array_equal(frames["lab"].depth, frames["sun_left"].depth)


def test_without_background_only_the_target_has_depth() -> None:
    s = Scenario(background=False, noise=False, frames=1)
    f = s.frame(0, labels=True)
    assert set(np.unique(s.last_labels)) == {0, 1}
    assert ((f.depth > 0) == (s.last_labels == 1)).all()
    assert f.depth_m()[f.depth > 0].min() > 1.4 and f.depth_m().max() < 2.6


def test_windowed_render_equals_casting_the_whole_scene() -> None:
    s = Scenario(noise=False, frames=40, spin_rate_dps=9.0)
    r = s.renderer
    for i in (0, 13, 39):
        T = s.target_pose(i)
        hit = r.scene(T).cast_rays(r.rays)
        z = hit["t_hit"].numpy()
        full = np.where(
            np.isfinite(z) & (z >= 0.5) & (z <= 4.5), np.floor(z.astype(np.float64) * 1000 + 0.5), 0
        )
        diff = np.abs(s.frame(i).depth.astype(int) - full)
        assert diff.max() <= 1 and (diff > 0).sum() < 20  # float32 rounding at .5 mm only


def test_the_thesis_box_filter_cuts_the_lab_away() -> None:
    """u 40..450, v 100..424, z <= 2.3 m (thesis tests) keeps the whole target and no lab."""
    s = Scenario(noise=False, frames=100, spin_rate_dps=3.6)
    for i in (0, 50, 99):
        z = s.frame(i, labels=True).depth_m()
        lab = s.last_labels
        box = np.zeros(z.shape, bool)
        box[100:425, 40:451] = True
        keep = box & (z > 0) & (z <= 2.3)
        assert ((lab == 2) & keep).sum() == 0
        assert keep[lab == 1].all()
