"""The constant-twist motion prior (`nodes/lib/motion_prior.py`) in a real Open3D pose graph.

A camera holding station beside a target spinning at 10 deg/s about an axis 2 m ahead: 48 key
frames 0.5 s apart (240 deg). The first 12 key frames' clouds constrain every direction, and
their steps are exact; the later steps carry roll noise (0.5 deg a step about the line of
sight) that their information says is nearly unobserved, as on the upper stage's end-on disc.
The prior fitted on the first 12 must pull the roll back; a motion that is not one constant
twist (its axis precessing 90 deg over the run) must get a weak prior.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from rvdslam.nodes.lib import motion_prior, se3

registration = o3d.pipelines.registration
KEYS, GOOD, DT = 48, 12, 0.5
RATE = np.radians(10.0)
STRONG = np.array([1e4, 1e4, 1e4, 1e6, 1e6, 1e6])  # Open3D order: rx ry rz x y z
WEAK_ROLL = STRONG * np.array([1, 1, 1e-5, 1, 1, 1])


def body_twist(axis: np.ndarray) -> np.ndarray:
    """The camera's twist per second about `axis` through the point 2 m ahead (camera frame)."""
    w = RATE * axis / np.linalg.norm(axis)
    return np.concatenate([-np.cross(w, [0.0, 0.0, 2.0]), w])


def constant_spin() -> list[np.ndarray]:
    eta = body_twist(np.array([0.3, 1.0, 0.2]))
    return [se3.exp(eta * DT * k) for k in range(KEYS)]


def precessing() -> list[np.ndarray]:
    """The spin axis turning 90 deg about the line of sight over the run."""
    poses = [np.eye(4)]
    for k in range(KEYS - 1):
        a = 0.5 * np.pi * k / KEYS
        poses.append(poses[-1] @ se3.exp(body_twist(np.array([np.cos(a), np.sin(a), 0.2])) * DT))
    return poses


def chained_graph(truth: list[np.ndarray], seed: int) -> registration.PoseGraph:
    """Odometry edges of `truth`, roll noise on the steps after GOOD, nodes chained from them."""
    rng = np.random.default_rng(seed)
    graph = registration.PoseGraph()
    graph.nodes.append(registration.PoseGraphNode(truth[0]))
    T = truth[0]
    for k in range(KEYS - 1):
        step = se3.inv(truth[k]) @ truth[k + 1]
        info = STRONG
        if k >= GOOD:
            step = step @ se3.exp(np.array([0, 0, 0, 0, 0, np.radians(rng.normal(0, 0.5))]))
            info = WEAK_ROLL
        T = T @ step
        graph.nodes.append(registration.PoseGraphNode(T))
        graph.edges.append(registration.PoseGraphEdge(k + 1, k, step, np.diag(info), False))
    return graph


def optimise(graph: registration.PoseGraph) -> None:
    option = registration.GlobalOptimizationOption(
        max_correspondence_distance=0.02, edge_prune_threshold=0.25, reference_node=0
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        registration.global_optimization(
            graph,
            registration.GlobalOptimizationLevenbergMarquardt(),
            registration.GlobalOptimizationConvergenceCriteria(),
            option,
        )


def poses_of(graph: registration.PoseGraph) -> list[np.ndarray]:
    return [np.array(n.pose) for n in graph.nodes]


def rotation_error_deg(truth: list[np.ndarray], est: list[np.ndarray]) -> float:
    """The largest rotation error of a key frame [deg]."""
    return max(
        float(np.degrees(se3.rotation_angle(se3.inv(a) @ b)))
        for a, b in zip(truth, est, strict=True)
    )


def fitted(poses: list[np.ndarray]) -> motion_prior.Fit | None:
    good = np.arange(KEYS) < GOOD
    stamps = DT * np.arange(KEYS)
    return motion_prior.fit(poses, stamps, good, np.zeros(KEYS, int), span=6, min_steps=5)


def test_the_prior_pulls_the_unobserved_roll_back() -> None:
    truth = constant_spin()
    graph = chained_graph(truth, seed=1)
    before = rotation_error_deg(truth, poses_of(graph))
    model = fitted(poses_of(graph))
    assert model is not None and model.steps == GOOD - 1
    assert np.allclose(model.twist, se3.log(se3.inv(truth[0]) @ truth[1]) / DT, atol=1e-9)
    assert model.misfit_deg < 1e-6 and model.weight(1.0) > 0.999

    def claim(s: int, t: int, T: np.ndarray) -> np.ndarray | None:
        if s <= GOOD:  # both ends well observed: nothing to claim
            return None
        return np.diag(10.0 * STRONG * np.array([0, 0, 1e-5, 0, 0, 0]) + 1e-2)

    stamps, segments = DT * np.arange(KEYS), np.zeros(KEYS, int)
    added = motion_prior.add_edges(graph, model, stamps, segments, 6, claim)
    assert len(added) == sum(min(6, s) for s in range(GOOD + 1, KEYS))
    optimise(graph)
    after = rotation_error_deg(truth, poses_of(graph))
    print(f"largest key-frame rotation error {before:.2f} -> {after:.3f} deg")
    assert before > 2.0  # the roll noise adds up to a few degrees
    assert after < 0.1 * before


def test_no_edges_across_lost_tracking() -> None:
    truth = constant_spin()
    model = fitted(truth)
    assert model is not None
    graph = registration.PoseGraph()
    segments = (np.arange(KEYS) >= 20).astype(int)
    added = motion_prior.add_edges(
        graph, model, DT * np.arange(KEYS), segments, 6, lambda s, t, T: np.eye(6)
    )
    assert added and all((s >= 20) == (t >= 20) for s, t in added)
    assert len(graph.edges) == len(added)


def test_a_motion_that_is_not_one_twist_gets_a_weak_prior() -> None:
    truth = precessing()
    model = motion_prior.fit(
        truth, DT * np.arange(KEYS), np.ones(KEYS, bool), np.zeros(KEYS, int), 6, 5
    )
    assert model is not None
    print(f"misfit {model.misfit_deg:.2f} deg, weight {model.weight(1.0):.3f}")
    assert model.weight(1.0) < 0.2
    # too few well-observed steps: no fit at all
    few = np.arange(KEYS) < 3
    assert motion_prior.fit(truth, DT * np.arange(KEYS), few, np.zeros(KEYS, int), 6, 5) is None
