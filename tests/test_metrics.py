"""rvdslam.nodes.lib.metrics against the evo package (to 1e-6) and against meshes of known geometry."""

from __future__ import annotations

import copy

import numpy as np
import open3d as o3d
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from rvdslam.nodes.lib import metrics, se3, tum
from tests.conftest import REDKITCHEN

GT = REDKITCHEN / "groundtruth.txt"
TOL = 1e-6


# --- trajectories --------------------------------------------------------------------------------
def perturb(
    stamps: np.ndarray, poses: np.ndarray, seed: int, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """An 'estimate' of a trajectory: another map frame, noise, a growing drift, a scale,
    jittered stamps and a few poses missing (so association has work to do)."""
    rng = np.random.default_rng(seed)
    n = len(poses)
    T_est_ref = se3.make(
        Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix(), [0.4, -1.2, 2.0]
    )
    out = []
    for k, T in enumerate(poses):
        frac = k / max(n - 1, 1)
        drift = se3.exp(
            np.r_[0.05 * frac, -0.02 * frac, 0.03 * frac, np.radians([1.5, -2.0, 3.0]) * frac]
        )
        noise = se3.exp(np.r_[rng.normal(0, 0.005, 3), rng.normal(0, np.radians(0.3), 3)])
        P = T_est_ref @ drift @ T @ noise
        P[:3, 3] *= scale
        out.append(P)
    jitter = rng.uniform(-0.004, 0.004, n)
    keep = np.ones(n, dtype=bool)
    keep[rng.choice(np.arange(1, n - 1), size=max(n // 10, 1), replace=False)] = False
    return (stamps + jitter)[keep], np.array(out)[keep]


def orbit(n: int = 300, rate_hz: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """A camera circling a target at 1.5 m, looking at it, with a slow vertical wobble."""
    stamps = 10.0 + np.arange(n) / rate_hz
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = np.array([1.5 * np.cos(a), 0.2 * np.sin(3 * a), 1.5 * np.sin(a)])
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        poses.append(se3.make(np.stack([x, y, z], axis=1), c))
    return stamps, np.array(poses)


def evo_traj(stamps: np.ndarray, poses: np.ndarray) -> PoseTrajectory3D:
    return PoseTrajectory3D(poses_se3=list(poses), timestamps=np.array(stamps))


@pytest.fixture(params=["redkitchen", "orbit"])
def pair(request: pytest.FixtureRequest) -> tuple:
    """(ref stamps, ref poses, est stamps, est poses)."""
    if request.param == "redkitchen":
        if not GT.exists():
            pytest.skip(f"real data not found at {REDKITCHEN}")
        t_ref, ref = tum.read_trajectory(GT)
    else:
        t_ref, ref = orbit()
    t_est, est = perturb(t_ref, ref, seed=7)
    return t_ref, ref, t_est, est


def evo_synced(t_ref, ref, t_est, est, max_gap):
    return evo_sync.associate_trajectories(
        evo_traj(t_ref, ref), evo_traj(t_est, est), max_diff=max_gap
    )


def assert_stats(ours: metrics.Stats, theirs: dict[str, float]) -> None:
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert getattr(ours, key) == pytest.approx(theirs[key], abs=TOL), key


# --- association ---------------------------------------------------------------------------------
@pytest.mark.parametrize("max_gap", [0.002, 0.01, 0.02])
def test_association_matches_evo(pair, max_gap: float) -> None:
    t_ref, ref, t_est, est = pair
    i_ref, i_est = metrics.match_stamps(t_ref, t_est, max_gap)
    r, e = evo_synced(t_ref, ref, t_est, est, max_gap)
    np.testing.assert_array_equal(t_ref[i_ref], r.timestamps)
    np.testing.assert_array_equal(t_est[i_est], e.timestamps)
    assert np.all(np.abs(t_ref[i_ref] - t_est[i_est]) <= max_gap)
    if max_gap == 0.01:
        assert i_ref.size == len(t_est)  # every estimate finds its frame


def test_association_swapped_and_empty() -> None:
    a = np.arange(10) * 0.1
    b = a[::3] + 0.001
    i_a, i_b = metrics.match_stamps(a, b, 0.01)
    np.testing.assert_array_equal(i_a, [0, 3, 6, 9])
    np.testing.assert_array_equal(i_b, [0, 1, 2, 3])
    i_b2, i_a2 = metrics.match_stamps(b, a, 0.01)
    np.testing.assert_array_equal(i_a2, i_a)
    np.testing.assert_array_equal(i_b2, i_b)
    assert metrics.match_stamps(a, b + 5.0, 0.01)[0].size == 0


# --- ATE -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["se3", "sim3"])
def test_ate_matches_evo(pair, method: str) -> None:
    t_ref, ref, t_est, est = pair
    if method == "sim3":
        t_est, est = perturb(t_ref, ref, seed=7, scale=0.8)
    i_ref, i_est = metrics.match_stamps(t_ref, t_est, 0.01)
    ours = metrics.ate(ref[i_ref], est[i_est], method)

    r, e = evo_synced(t_ref, ref, t_est, est, 0.01)
    e = copy.deepcopy(e)
    R, t, s = e.align(r, correct_scale=method == "sim3")
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    assert_stats(ours.trans_m, ape.get_all_statistics())
    np.testing.assert_allclose(ours.alignment.T[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(ours.alignment.T[:3, 3], t, atol=1e-9)
    assert ours.alignment.scale == pytest.approx(s, abs=1e-9)
    if method == "sim3" and np.ptp(ref[:, :3, 3], axis=0).max() > 1.0:  # well-conditioned
        assert ours.alignment.scale == pytest.approx(1 / 0.8, rel=0.02)
    # the perturbation has a 5 mm noise and a few cm of drift: ATE of that order
    assert 0.004 < ours.trans_m.rmse < 0.05


def test_ate_of_a_rigidly_moved_copy_is_zero() -> None:
    _, ref = orbit(120)
    T = se3.make(Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix(), [1.0, 2.0, 3.0])
    res = metrics.ate(ref, T @ ref)
    assert res.trans_m.max < 1e-9
    np.testing.assert_allclose(res.alignment.T, se3.inv(T), atol=1e-9)


def test_degenerate_alignment_falls_back_to_origin() -> None:
    ref = np.repeat(np.eye(4)[None], 5, axis=0)
    res = metrics.ate(ref, ref.copy())
    assert res.alignment.method.startswith("origin")
    assert res.trans_m.max == 0.0


# --- RPE -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("delta,all_pairs", [(1, False), (5, False), (5, True)])
def test_rpe_frames_matches_evo(pair, delta: int, all_pairs: bool) -> None:
    t_ref, ref, t_est, est = pair
    i_ref, i_est = metrics.match_stamps(t_ref, t_est, 0.01)
    ours = metrics.rpe(ref[i_ref], est[i_est], delta, "frames", all_pairs=all_pairs)
    r, e = evo_synced(t_ref, ref, t_est, est, 0.01)
    for relation, stats in (
        (evo_metrics.PoseRelation.translation_part, ours.trans_m),
        (evo_metrics.PoseRelation.rotation_angle_deg, ours.rot_deg),
    ):
        m = evo_metrics.RPE(relation, delta, evo_metrics.Unit.frames, all_pairs=all_pairs)
        m.process_data((r, e))
        assert_stats(stats, m.get_all_statistics())
        assert ours.pairs == len(m.error)
    assert ours.rot_deg.mean > 0.1  # 0.3 deg noise per axis


def test_rpe_seconds_equals_frames_on_uniform_stamps() -> None:
    """evo has no time delta; on a uniform 30 Hz trajectory 1/3 s is 10 frames."""
    t_ref, ref = orbit()
    t_est, est_full = t_ref, perturb_full(ref)
    for all_pairs in (False, True):
        ours = metrics.rpe(ref, est_full, 10 / 30, "seconds", stamps=t_est, all_pairs=all_pairs)
        r, e = evo_traj(t_ref, ref), evo_traj(t_est, est_full)
        m = evo_metrics.RPE(
            evo_metrics.PoseRelation.translation_part,
            10,
            evo_metrics.Unit.frames,
            all_pairs=all_pairs,
        )
        m.process_data((r, e))
        assert ours.pairs == len(m.error) == (290 if all_pairs else 29)
        assert_stats(ours.trans_m, m.get_all_statistics())
        m = evo_metrics.RPE(
            evo_metrics.PoseRelation.rotation_angle_deg,
            10,
            evo_metrics.Unit.frames,
            all_pairs=all_pairs,
        )
        m.process_data((r, e))
        assert_stats(ours.rot_deg, m.get_all_statistics())


def perturb_full(ref: np.ndarray, seed: int = 3) -> np.ndarray:
    """Noise and drift on every pose, no pose dropped."""
    rng = np.random.default_rng(seed)
    n = len(ref)
    return np.array(
        [
            se3.exp(np.r_[0.01 * k / n, 0, 0, 0, np.radians(2.0) * k / n, 0])
            @ T
            @ se3.exp(np.r_[rng.normal(0, 0.003, 3), rng.normal(0, np.radians(0.2), 3)])
            for k, T in enumerate(ref)
        ]
    )


def test_rpe_seconds_tolerates_jittered_stamps() -> None:
    t = np.arange(100) / 30 + np.random.default_rng(1).uniform(-0.003, 0.003, 100)
    pairs = metrics.pairs_by_time(t, 1.0)
    assert len(pairs) == 3
    np.testing.assert_array_equal(pairs[:, 1] - pairs[:, 0], 30)
    every = metrics.pairs_by_time(t, 1.0, all_pairs=True)
    assert 70 <= len(every) <= 72  # the last starts pair with the last frame, 29 frames on
    np.testing.assert_array_less(np.abs(t[every[:, 1]] - t[every[:, 0]] - 1.0), 0.05 + 1e-12)


# --- end drift, tracking loss --------------------------------------------------------------------
def test_end_drift_matches_evo_and_known_drift(pair) -> None:
    t_ref, ref, t_est, est = pair
    i_ref, i_est = metrics.match_stamps(t_ref, t_est, 0.01)
    Q, P = ref[i_ref], est[i_est]
    ours = metrics.end_drift(Q, P, t_est[i_est])
    r, e = evo_synced(t_ref, ref, t_est, est, 0.01)
    n = len(Q)
    for relation, value in (
        (evo_metrics.PoseRelation.translation_part, ours.trans_m),
        (evo_metrics.PoseRelation.rotation_angle_deg, ours.rot_deg),
    ):
        m = evo_metrics.RPE(relation, n - 1, evo_metrics.Unit.frames)
        m.process_data((r, e))
        assert len(m.error) == 1
        assert value == pytest.approx(m.error[0], abs=TOL)
    assert ours.duration_s == pytest.approx(t_est[i_est][-1] - t_est[i_est][0])


def test_end_drift_of_a_pure_drift() -> None:
    """Estimate = gt with 2 deg about z and 3 cm along x added at the end only."""
    _, ref = orbit(90)
    est = ref.copy()
    D = se3.make(Rotation.from_euler("z", 2.0, degrees=True).as_matrix(), [0.03, 0, 0])
    est[-1] = ref[-1] @ D
    res = metrics.end_drift(ref, est)
    assert res.trans_m == pytest.approx(0.03, abs=1e-9)
    assert res.rot_deg == pytest.approx(2.0, abs=1e-9)
    assert res.gt_path_m > 9.0  # almost a full 1.5 m circle


def test_tracking_loss() -> None:
    res = metrics.tracking_loss(np.array([True, True, False, True, False, True, True, True]))
    assert (res.frames, res.lost, res.lost_fraction) == (8, 2, 0.25)
    assert res.to_dict() == {"frames": 8, "lost": 2, "lost_fraction": 0.25}


def test_se3_helpers_work_on_one_transform_and_on_a_batch(pair) -> None:
    """The metrics use se3's batched inverse and angle; each matches the one-at-a-time form."""
    _, ref, _, est = pair
    batch = se3.inv(est[:5])
    for k in range(5):
        np.testing.assert_allclose(batch[k] @ est[k], np.eye(4), atol=1e-12)
        np.testing.assert_allclose(se3.inv(est[k]), batch[k])
    angles = se3.rotation_angle(se3.inv(ref[:5]) @ est[:5])
    assert angles.shape == (5,)
    singles = [se3.rotation_angle(se3.inv(ref[k]) @ est[k]) for k in range(5)]
    assert all(isinstance(a, float) for a in singles)
    np.testing.assert_allclose(angles, singles)
    tiny = se3.exp(np.array([0, 0, 0, 1e-9, 0, 0]))  # where arccos of the trace gives 0
    assert se3.rotation_angle(tiny) == pytest.approx(1e-9, rel=1e-6)


# --- reconstruction ------------------------------------------------------------------------------
def sphere(
    radius: float, center=(0.0, 0.0, 0.0), resolution: int = 120
) -> tuple[np.ndarray, np.ndarray]:
    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    return np.asarray(m.vertices) + np.asarray(center), np.asarray(m.triangles)


def test_concentric_spheres_distance_is_the_radius_gap() -> None:
    gt_v, gt_f = sphere(0.10)
    est_v, est_f = sphere(0.103)
    res = metrics.reconstruction(est_v, est_f, gt_v, gt_f, tolerance_m=0.005, samples=5000)
    assert res.accuracy_median_m == pytest.approx(0.003, abs=1e-4)
    assert res.accuracy_p95_m == pytest.approx(0.003, abs=1e-4)
    assert res.completeness == 1.0 and res.precision == 1.0 and res.fscore == 1.0
    tight = metrics.reconstruction(est_v, est_f, gt_v, gt_f, tolerance_m=0.002, samples=5000)
    assert tight.completeness == 0.0 and tight.precision == 0.0


def test_shifted_sphere_distances_are_analytic() -> None:
    """Points of a sphere shifted by s lie | |p - c| - r | from the original: 0 to s."""
    r, shift = 0.1, 0.01
    gt_v, gt_f = sphere(r)
    est_v, est_f = sphere(r, center=(shift, 0, 0))
    pts = metrics.sample_surface(est_v, est_f, 4000, seed=5)
    d = metrics.surface_distances(pts, gt_v, gt_f)
    analytic = np.abs(np.linalg.norm(pts, axis=1) - r)
    np.testing.assert_allclose(d, analytic, atol=5e-5)  # tessellation of a 120-step sphere
    assert d.max() == pytest.approx(shift, abs=1e-4)
    res = metrics.reconstruction(est_v, est_f, gt_v, gt_f, samples=4000, seed=5)
    assert res.accuracy_median_m == pytest.approx(np.median(analytic), abs=1e-4)
    assert res.accuracy_p95_m == pytest.approx(np.percentile(analytic, 95), abs=2e-4)
    # completeness: gt points p with | |p - shift| - r | <= 5 mm (same samples as inside)
    gt_pts = metrics.sample_surface(gt_v, gt_f, 4000, seed=6)
    expected = np.abs(np.linalg.norm(gt_pts - [shift, 0, 0], axis=1) - r) <= 0.005
    assert res.completeness == pytest.approx(expected.mean(), abs=0.005)
    assert 0.3 < res.completeness < 0.7


def test_half_a_plane_is_half_complete() -> None:
    gt_v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    est_v = gt_v * [0.5, 1, 1] + [0, 0, 0.001]  # the left half, 1 mm off
    res = metrics.reconstruction(est_v, quad, gt_v, quad, tolerance_m=0.005, samples=20000)
    assert res.accuracy_median_m == pytest.approx(0.001, abs=1e-6)
    assert res.completeness == pytest.approx(0.505, abs=0.015)  # half plus a 5 mm band
    assert res.precision == 1.0
    pts_only = metrics.reconstruction(est_v, np.zeros((0, 3), int), gt_v, quad, samples=2000)
    assert pts_only.est_samples == 4


def test_sampling_is_uniform_and_deterministic() -> None:
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [3, 0, 0], [3, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])  # areas 2 : 1 in x<2 : x>2
    a = metrics.sample_surface(v, f, 30000, seed=2)
    np.testing.assert_array_equal(a, metrics.sample_surface(v, f, 30000, seed=2))
    assert np.mean(a[:, 0] < 2) == pytest.approx(2 / 3, abs=0.01)
    assert np.all((a[:, 1] >= 0) & (a[:, 1] <= 1) & (a[:, 0] <= 3))
