"""A constant-twist motion prior fitted to the whole run at the end of the stream (issue 12).

A target spinning about a fixed axis, seen from a camera that holds its station, moves the
camera in the target's (map) frame as T(t) = exp(t zeta) T(0) for one map-frame twist zeta; in
the camera's own frame that is one constant body twist eta = Ad(T(0)^-1) zeta, so the relative
pose of any two key frames is T_i^-1 T_j = exp((t_j - t_i) eta), whatever the key frames'
poses. Once the loops are closed and the graph refined, `fit` starts eta from the steps between
key frames whose own clouds constrain all six directions (a per-component median of their
per-second twists: robust to a wrong step) and takes it to the twist that best explains every
edge of the graph in that edge's own information (robust least squares; where some key frames
observe no rotation, only the edges within `gate_deg` of that start, since there the refined
pairs can be wrong by far more than the graph's noise - the sphere's): the loops, a
revolution long, pin the rate, and the clouds' strong directions the axis, while the errors
the graph's poses carry in their weak directions (the stage's roll) do not enter. It measures
how well one twist explains the run: the median rotation by which the graph's relative poses
of the well-constrained key frames, up to `span` apart, depart from the model's
(`misfit_deg`). A constant spin leaves only the graph's noise there; a tumble, or a hand-held
camera, departs by more the longer the span, and `weight` falls with the misfit, to nothing
beyond a bound. `add_edges` then puts edges in the pose graph carrying the model's relative
pose in the directions the clouds leave weak (the stage's roll, every rotation of the bare
sphere), as Tweddle et al.'s factor graph of a tumbling SPHERES target adds dynamics factors.

Key frames whose own clouds constrain no rotation at all (the bare sphere) cannot test the
model, nor can the graph's poses beside them (on the sphere even the true twist misfits them
by 5.9 deg, their noise): there the model is all that is known, and `inferred` says which
stretches of the run its rotation came from, so a user reads "inferred from a constant spin,
not observed".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.edge_information import O3D_ORDER

if TYPE_CHECKING:
    import open3d as o3d


@dataclass(frozen=True)
class Fit:
    """The fitted body twist per second (x y z rx ry rz, camera frame) and how well it fits:
    `steps` key-frame steps it was taken from, `pairs` key-frame pairs the misfit was measured
    on, and the misfit, the median rotation of those pairs' relative poses away from the
    model's [deg]."""

    twist: np.ndarray
    steps: int
    pairs: int
    misfit_deg: float

    def predict(self, seconds: float) -> np.ndarray:
        """T_i^-1 T_j predicted for key frames `seconds` apart."""
        return se3.exp(self.twist * seconds)

    def weight(self, misfit_ref_deg: float, misfit_max_deg: float) -> float:
        """The prior's weight, 1 for a perfect fit, halved at `misfit_ref_deg` of misfit and
        falling with its square beyond, 0 beyond `misfit_max_deg`: a run that is not one
        constant twist gets none."""
        if self.misfit_deg > misfit_max_deg:
            return 0.0
        return 1.0 / (1.0 + (self.misfit_deg / misfit_ref_deg) ** 2)

    def summary(self) -> dict[str, Any]:
        w = self.twist[3:]
        return {
            "rate_deg_s": round(float(np.degrees(np.linalg.norm(w))), 4),
            # the target's spin axis in the station-keeping camera's frame (a constant): the
            # camera turns about it the other way round the target, so its body twist's
            # rotation is minus the spin (checked on the main job's ground truth)
            "spin_axis_camera": [
                round(float(a), 4) for a in -w / max(float(np.linalg.norm(w)), 1e-12)
            ],
            "steps": self.steps,
            "pairs": self.pairs,
            "misfit_deg": round(self.misfit_deg, 4),
        }


def weight(model: Fit, free: np.ndarray, misfit_ref_deg: float, misfit_max_deg: float) -> float:
    """The prior's weight: 1 when some key frames' clouds constrain no rotation (`free`), the
    model being all that is known of them, whatever its misfit against the graph's poses (on
    the sphere even the true twist misfits them by 5.9 deg: their noise; a target tumbling
    where nothing is observed gets the constant spin too, no measurement can refuse it);
    otherwise `Fit.weight`, so a tumble seen all along gets none."""
    return 1.0 if np.any(free) else model.weight(misfit_ref_deg, misfit_max_deg)


def _good_in_one_stretch(good: np.ndarray, segments: np.ndarray, i: int, j: int) -> bool:
    """Key frames i and j both qualify and lie in one tracked stretch."""
    return bool(good[i] and good[j] and segments[i] == segments[j])


# An edge of the pose graph: (source, target, T_target_source, 6x6 information, Open3D order)
Edge = tuple[int, int, np.ndarray, np.ndarray]


def fit(
    poses: list[np.ndarray],
    stamps: np.ndarray,
    good: np.ndarray,
    segments: np.ndarray,
    span: int,
    min_steps: int,
    edges: list[Edge],
    gate_deg: float | None,
) -> Fit | None:
    """The constant body twist of the key frames' `poses` (T_map_camera) at `stamps` [s]:
    started from the steps between consecutive key frames that are both `good` (their clouds
    constrain every direction) and in one `segments` stretch (None with fewer than
    `min_steps` of them), then fitted to those of the graph's `edges` whose relative pose the
    start predicts to within `gate_deg` (None: every edge; `fit_edges`). The misfit is
    measured on every such pair up to `span` key frames apart.

    Fitted to the edges rather than the poses' steps alone (replays of the 10 deg/s study's
    model-tracker runs, rate against the true 10 deg/s): upper_stage 10.023 -> 10.0001 deg/s,
    cubesat 10.0011 -> 10.0005, geo 10.0084 -> 10.0001, debris 10.0144 -> 10.0011."""
    stamps = np.asarray(stamps, dtype=float)
    twists = []
    for i in range(len(poses) - 1):
        dt = stamps[i + 1] - stamps[i]
        if dt > 0 and _good_in_one_stretch(good, segments, i, i + 1):
            twists.append(se3.log(se3.inv(poses[i]) @ poses[i + 1]) / dt)
    if len(twists) < min_steps:
        return None
    start = np.median(np.array(twists), axis=0)
    gated = edges if gate_deg is None else agreeing(edges, start, stamps, gate_deg)
    twist = fit_edges(start, stamps, gated)
    misfits = []
    for i in range(len(poses)):
        for j in range(i + 1, min(i + span + 1, len(poses))):
            if _good_in_one_stretch(good, segments, i, j):
                model = se3.exp(twist * (stamps[j] - stamps[i]))
                graph = se3.inv(poses[i]) @ poses[j]
                misfits.append(np.degrees(se3.rotation_angle(se3.inv(model) @ graph)))
    return Fit(twist, len(twists), len(misfits), float(np.median(misfits)))


def agreeing(
    edges: list[Edge], twist: np.ndarray, stamps: np.ndarray, gate_deg: float
) -> list[Edge]:
    """The `edges` whose T_target_source departs from `twist`'s relative pose by at most
    `gate_deg` of rotation. On the sphere the refinement's pairs, chosen by the graph's wrong
    poses, are 11-116 deg off the truth where the stub is in view: fitted to every edge, the
    twist went from the steps' median (9.975 deg/s, axis 4.6 deg off) to 12.0 deg/s, axis 54
    deg off; to the edges within 1 deg of the median, 9.979 deg/s, axis 3.2 deg off."""
    stamps = np.asarray(stamps, dtype=float)
    out = []
    for s, t, T, info in edges:
        model = se3.exp(twist * float(stamps[s] - stamps[t]))
        if np.degrees(se3.rotation_angle(se3.inv(np.asarray(T)) @ model)) <= gate_deg:
            out.append((s, t, T, info))
    return out


def inferred(free: np.ndarray, stamps: np.ndarray, model: Fit) -> list[dict[str, float]]:
    """The stretches of consecutive `free` key frames (their clouds constrain no rotation),
    from the first's stamp to the last's [s] and the spin `model` turns the target through
    from the run's first key frame to each [deg]: where the rotation is inferred from the
    constant spin, not observed."""
    stamps = np.asarray(stamps, dtype=float)
    rate = float(np.degrees(np.linalg.norm(model.twist[3:])))
    spans, k = [], 0
    while k < len(free):
        if not free[k]:
            k += 1
            continue
        end = k
        while end + 1 < len(free) and free[end + 1]:
            end += 1
        t0, t1 = float(stamps[k] - stamps[0]), float(stamps[end] - stamps[0])
        spans.append({"keyframes": end - k + 1, "from_s": round(t0, 3), "to_s": round(t1, 3),
                      "from_deg": round(rate * t0, 1), "to_deg": round(rate * t1, 1)})  # fmt: skip
        k = end + 1
    return spans


def fit_edges(start: np.ndarray, stamps: np.ndarray, edges: list[Edge]) -> np.ndarray:
    """The body twist per second, from `start`, whose relative poses exp((t_s - t_t) eta)
    best match the `edges`' T_target_source, each residual whitened by its edge's information
    (so an edge counts only where its data constrains it) under a soft-L1 loss (a wrong edge
    counts less than with squares)."""
    from scipy.optimize import least_squares

    rows = []
    for s, t, T, info in edges:
        # an edge may carry no information in some directions (an anchored edge's: only the
        # weak ones), where Cholesky refuses: a ridge of 1e-12 of its largest value
        A = np.asarray(info)[np.ix_(O3D_ORDER, O3D_ORDER)]
        if not A.any():
            continue
        root = np.linalg.cholesky(A + 1e-12 * np.abs(A).max() * np.eye(6)).T
        rows.append((se3.inv(np.asarray(T)), float(stamps[s] - stamps[t]), root))
    if not rows:
        return start

    def residuals(eta: np.ndarray) -> np.ndarray:
        return np.concatenate([R @ se3.log(T_inv @ se3.exp(eta * dt)) for T_inv, dt, R in rows])

    scale = np.abs(start) + 1e-3  # the twist's components differ by orders of magnitude
    return np.asarray(least_squares(residuals, start, loss="soft_l1", x_scale=scale).x)


# (source j, target i, predicted T_i^-1 T_j) -> the edge's 6x6 information, None: no edge
Claim = Callable[[int, int, np.ndarray], "np.ndarray | None"]


def add_edges(
    graph: o3d.pipelines.registration.PoseGraph,
    model: Fit,
    stamps: np.ndarray,
    segments: np.ndarray,
    span: int,
    claim: Claim,
) -> set[tuple[int, int]]:
    """Add to `graph` an edge j -> i carrying `model`'s relative pose for every key-frame pair
    i < j <= i + `span` in one tracked stretch (across lost tracking nothing is known), with
    the information `claim` gives it (certain edges: the line process does not prune them);
    returns the (source, target) pairs added."""
    from open3d.pipelines import registration

    stamps = np.asarray(stamps, dtype=float)
    added = set()
    for i in range(len(stamps)):
        for j in range(i + 1, min(i + span + 1, len(stamps))):
            if segments[i] != segments[j] or not stamps[j] > stamps[i]:
                continue
            T = model.predict(float(stamps[j] - stamps[i]))
            info = claim(j, i, T)
            if info is not None:
                graph.edges.append(registration.PoseGraphEdge(j, i, T, info, uncertain=False))
                added.add((j, i))
    return added
