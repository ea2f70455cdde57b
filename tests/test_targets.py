"""The target library: every body renders, its ground truth lands on its mesh, determinism, and
a clear error for an unknown name."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.lib import camera
from rvdslam.nodes.scene.targets import TARGET_NAMES, target
from tests.conftest import rvdslam


def _distances(mesh, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh.vertices.astype(np.float32), mesh.triangles.astype(np.uint32))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_the_library_has_six_bodies_of_lab_size() -> None:
    assert len(TARGET_NAMES) >= 6 and TARGET_NAMES[0] == "geo"
    assert Scenario.Params().target == "geo"  # the default: older graphs stay valid
    for name in TARGET_NAMES:
        mesh = target(name).build(0)
        extent = mesh.vertices.max(0) - mesh.vertices.min(0)
        assert 0.5 < extent.max() < 1.4, (name, extent)  # a lab mock-up seen at 1.5-3 m
        assert np.linalg.norm(mesh.vertices, axis=1).max() < 0.8  # about its centre of mass


@pytest.mark.parametrize("name", TARGET_NAMES)
@pytest.mark.parametrize("motion", ["spin", "tumble"])
def test_every_target_renders_and_its_ground_truth_lands_on_its_mesh(name, motion) -> None:
    s = Scenario(target=name, motion=motion, noise=False, spin_rate_dps=30.0, frames=31)
    mesh = s.target.transformed(s.T_map_body)  # what target.ply holds
    for i in (0, 30):  # 0 and 60 deg on
        f = s.frame(i, labels=True)
        z = np.where(s.last_labels == 1, f.depth_m(), 0)
        pts = camera.backproject(z, f.fx, f.fy, f.cx, f.cy)
        assert len(pts) > 3000, (name, i, len(pts))
        d = _distances(mesh, camera.transform(f.gt_pose, pts))
        # 1 mm depth quantisation: half a millimetre at most along the ray
        assert np.median(d) < 0.3e-3 and np.percentile(d, 95) < 0.6e-3 and d.max() < 1e-3


def test_same_params_give_identical_frames() -> None:
    params = dict(target="debris", motion="tumble", spin_rate_dps=10.0, frames=20, seed=3)
    a, b = Scenario(**params), Scenario(**params)
    b.frame(2)  # order does not matter
    fa, fb = a.frame(17), b.frame(17)
    np.testing.assert_array_equal(fa.depth, fb.depth)
    np.testing.assert_array_equal(fa.color, fb.color)
    np.testing.assert_array_equal(fa.gt_pose, fb.gt_pose)
    # the debris shape follows the seed: another seed, another fragment
    assert not np.array_equal(
        target("debris").build(3).vertices, target("debris").build(4).vertices
    )


def test_an_unknown_target_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="choose from geo, upper_stage"):
        target("rocket")
    with pytest.raises(ValueError, match="'geo', 'upper_stage'"):
        Scenario(target="rocket")
    res = rvdslam("scenario", "--out", "/nonexistent/never", "--target", "rocket")
    assert res.returncode == 2 and "'sphere'" in res.stderr and "target" in res.stderr
    listed = rvdslam("scenario", "--list")
    assert listed.returncode == 0
    assert [line.split()[0] for line in listed.stdout.splitlines()] == list(TARGET_NAMES)


def test_sun_direction_moves_the_light_but_not_the_depth() -> None:
    a = Scenario(target="cubesat", noise=False, frames=1)
    b = Scenario(target="cubesat", noise=False, frames=1, sun_direction=(-1.0, 0.0, -0.2))
    fa, fb = a.frame(0), b.frame(0)
    np.testing.assert_array_equal(fa.depth, fb.depth)
    assert np.abs(fa.color.astype(int) - fb.color.astype(int)).mean() > 1.0
