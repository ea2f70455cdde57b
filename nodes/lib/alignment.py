"""Checked cloud-to-cloud ICP for the pose graph: multi-scale point-to-plane ICP, the gates an
answer must pass (fitness, RMSE scaled by the sensor's noise, correction of the guess measured
at the view), and the search for a rival answer from rotated starts.

Corrections are measured where the target is, not at the camera: a 4 deg correction about a
target 2 m away moves the camera origin by 140 mm. Measured at the camera, 20 of 67 key-frame
edges after KISS-ICP on the debris target were refused on the 0.1 m bound (their ICP was right
to 1-10 mm and 0.1-0.4 deg, the tracker's guess wrong by 100-330 mm) and the chain of refined
and unrefined edges ended worse than the odometry (ATE 210 -> 293 mm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rvdslam.nodes.lib import degeneracy, se3
from rvdslam.nodes.lib.serial import open3d_serial

if TYPE_CHECKING:
    import open3d as o3d


def registration() -> Any:
    """Open3D's registration module, imported on first use: node modules load without
    Open3D (about 1 s of CPU to import) for `rvdslam check` and `rvdslam nodes`."""
    import open3d as o3d

    return o3d.pipelines.registration


@dataclass
class Alignment:
    """An ICP answer and whether it passed: `T_target_source`, its fitness and inlier RMSE
    [m], how far it moved the guess (the view's centroid [m], rotation [deg]), and why not."""

    accepted: bool
    T_target_source: np.ndarray
    fitness: float
    rmse: float
    correction_m: float
    correction_deg: float
    reason: str = ""


@dataclass(frozen=True)
class Gate:
    """What an answer must meet: fitness at least, RMSE at most [m], correction at most
    (translation of the view's centroid [m], rotation [deg])."""

    min_fitness: float
    max_rmse: float
    max_m: float
    max_deg: float


def rmse_limit(sigmas: float, depth_m: float, voxel_size: float) -> float:
    """`sigmas` times the RMSE that noise alone gives an aligned pair at `depth_m`: the
    sensor's axial noise there (`degeneracy.axial_noise_m`) and half a voxel of sampling."""
    noise = float(degeneracy.axial_noise_m(depth_m))
    return sigmas * float(np.hypot(noise, 0.5 * voxel_size))


def correction(T_guess: np.ndarray, T: np.ndarray, pivot: np.ndarray) -> tuple[float, float]:
    """How far `T` is from `T_guess` at `pivot` (a source-frame point, the view's centroid):
    translation of that point [m] and rotation [deg]."""
    c = np.append(pivot, 1.0)
    D = se3.inv(T_guess) @ T
    return float(np.linalg.norm((T - T_guess) @ c)), float(np.degrees(se3.rotation_angle(D)))


def centroid(cloud: o3d.geometry.PointCloud) -> np.ndarray:
    pts = np.asarray(cloud.points)
    return pts.mean(axis=0) if len(pts) else np.zeros(3)


def icp(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    guess: np.ndarray,
    distances: list[float],
    iterations: int = 30,
    *,
    generalized: bool = False,
) -> tuple[np.ndarray, float, float]:
    """Point-to-plane ICP (`generalized`: plane-to-plane, Segal et al. 2009) from `guess`,
    coarse to fine over `distances`, on one thread (so repeatable): T_target_source, fitness
    and inlier RMSE of the finest level."""
    reg = registration()
    estimation = (
        reg.TransformationEstimationForGeneralizedICP()
        if generalized
        else reg.TransformationEstimationPointToPlane()
    )
    align = reg.registration_generalized_icp if generalized else reg.registration_icp
    T, r = guess, None
    with open3d_serial():
        for d in distances:
            r = align(
                source, target, d, T, estimation,
                reg.ICPConvergenceCriteria(max_iteration=iterations),
            )  # fmt: skip
            T = np.array(r.transformation)
    assert r is not None, "no ICP distances"
    return T, float(r.fitness), float(r.inlier_rmse)


def checked(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    guess: np.ndarray,
    distances: list[float],
    gate: Gate,
    iterations: int = 30,
) -> Alignment:
    """`icp`, then `gate`: the first test failed is the reason."""
    T, fitness, rmse = icp(source, target, guess, distances, iterations)
    dm, dd = correction(guess, T, centroid(source))
    reason = ""
    if fitness < gate.min_fitness:
        reason = f"fitness {fitness:.2f} < {gate.min_fitness:.2f}"
    elif rmse > gate.max_rmse:
        reason = f"rmse {rmse * 1000:.1f} mm > {gate.max_rmse * 1000:.1f} mm"
    elif dm > gate.max_m or dd > gate.max_deg:
        reason = (
            f"correction {dm * 1000:.0f} mm {dd:.1f} deg beyond "
            f"{gate.max_m * 1000:.0f} mm {gate.max_deg:.1f} deg"
        )
    return Alignment(not reason, T, fitness, rmse, dm, dd, reason)


def rival_deg(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    guess: np.ndarray,
    best: Alignment,
    weak: degeneracy.Constraint,
    starts_deg: list[float],
    flips: bool,
    distances: list[float],
) -> float:
    """The largest angle from `best` to an answer ICP finds as well (fitness within 5 %, RMSE
    within 5 %) from `guess` turned about the alignment's weakest rotation axis (the first
    eigen-direction of `weak`, weakest first, that is mostly rotation) through the view's
    centroid by each of `starts_deg`, and (`flips`) by 180 deg about each principal axis of
    the target cloud. On the upper stage a revolution apart, a view matched against the one
    half a turn away (its end-over-end mirror) passed fitness 0.82, RMSE 6.3 mm, a 7.6 deg
    correction and the conditioning test, wrong by 180 deg; the flipped starts exposed it."""
    rotational = [j for j in range(6) if np.linalg.norm(weak.vectors[3:, j]) > 0.5]
    j = rotational[0] if rotational else 5
    # the whole weakest motion about the pivot (rotation and the translation that goes with
    # it: a sphere turns about its centre, not about the visible cap's centroid), scaled so
    # that its rotation is one radian; a turn about the pivot alone moved the sphere's
    # surface off itself, and 9 false loops there (64-103 deg wrong) had no rival
    screw = weak.vectors[:, j] / np.array([1.0, 1.0, 1.0, *[weak.lever_m] * 3])
    screw = screw / np.linalg.norm(screw[3:])
    starts = [np.radians(a) * screw for a in starts_deg]
    if flips:
        pts = np.asarray(target.points)
        _, _, principal = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
        starts += [np.concatenate([np.zeros(3), np.pi * v]) for v in principal]
    pivot = se3.make(t=weak.pivot)
    worst = 0.0
    for twist in starts:
        turn = pivot @ se3.exp(twist) @ se3.inv(pivot)
        T, fitness, rmse = icp(source, target, turn @ guess, distances)
        if fitness >= 0.95 * best.fitness and rmse <= 1.05 * best.rmse:
            worst = max(
                worst, float(np.degrees(se3.rotation_angle(se3.inv(best.T_target_source) @ T)))
            )
    return worst
