"""The constant-twist motion prior (`nodes/lib/motion_prior.py`) in a real Open3D pose graph.

A camera holding station beside a target spinning at 10 deg/s about an axis 2 m ahead: 48 key
frames 0.5 s apart (240 deg). The first 12 key frames' clouds constrain every direction, and
their steps are exact; the later steps carry roll noise (0.5 deg a step about the line of
sight) that their information says is nearly unobserved, as on the upper stage's end-on disc.
The prior fitted on the first 12 must pull the roll back; a motion that is not one constant
twist (its axis precessing 90 deg over the run) must get a weak prior, and none beyond the
misfit bound. Where the clouds constrain no rotation at all for the first half of the run (the
bare sphere), the model fitted on the second half must carry those key frames' poses. When every key frame qualifies but the later steps' roll is wrong (the upper
stage's side views: their clouds pass the self test, their roll still adds up), the fit to the
graph's edges in their own information must still find the true twist.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import open3d as o3d

from rvdslam.nodes.lib import motion_prior, se3

registration = o3d.pipelines.registration
KEYS, GOOD, DT = 48, 12, 0.5
RATE = np.radians(10.0)
STRONG = np.array([1e4, 1e4, 1e4, 1e6, 1e6, 1e6])  # Open3D order: rx ry rz x y z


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


def chained_graph(
    truth: list[np.ndarray],
    seed: int,
    roll_deg: float = 0.0,
    noisy_from: int = GOOD,
    turning: bool = False,
) -> registration.PoseGraph:
    """Odometry edges of `truth`, roll noise (mean `roll_deg`) on the steps from `noisy_from`
    about the line of sight, where their information is weak (`turning`: every other step
    about the camera's x instead, as the weak direction turns with the view), nodes chained
    from them."""
    rng = np.random.default_rng(seed)

    def noisy(k: int) -> tuple[np.ndarray, np.ndarray] | None:
        if k < noisy_from:
            return None
        axis = 0 if turning and k % 2 else 2  # rx or rz (Open3D order)
        noise = np.zeros(6)
        noise[3 + axis] = np.radians(rng.normal(roll_deg, 0.5))
        return noise, np.where(np.arange(6) == axis, 1e-5, 1.0)

    return chained(truth, noisy)


def chained(
    truth: list[np.ndarray], noisy: Callable[[int], tuple[np.ndarray, np.ndarray] | None]
) -> registration.PoseGraph:
    """Odometry edges of `truth`'s steps, step k turned by `noisy(k)`'s twist with its
    information scaled by its factors (None: exact and strong), nodes chained from them."""
    graph = registration.PoseGraph()
    graph.nodes.append(registration.PoseGraphNode(truth[0]))
    T = truth[0]
    for k in range(KEYS - 1):
        step, info = se3.inv(truth[k]) @ truth[k + 1], STRONG
        off = noisy(k)
        if off is not None:
            step, info = step @ se3.exp(off[0]), STRONG * off[1]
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


def edges_of(graph: registration.PoseGraph) -> list[motion_prior.Edge]:
    return [
        (e.source_node_id, e.target_node_id, np.array(e.transformation), np.array(e.information))
        for e in graph.edges
    ]


def fitted(
    graph: registration.PoseGraph, good: np.ndarray | None = None
) -> motion_prior.Fit | None:
    good = np.arange(KEYS) < GOOD if good is None else good
    stamps = DT * np.arange(KEYS)
    return motion_prior.fit(
        poses_of(graph), stamps, good, np.zeros(KEYS, int), 6, 5, edges_of(graph), 3.0
    )


def test_the_prior_pulls_the_unobserved_roll_back() -> None:
    truth = constant_spin()
    graph = chained_graph(truth, seed=1)
    before = rotation_error_deg(truth, poses_of(graph))
    model = fitted(graph)
    assert model is not None and model.steps == GOOD - 1
    # the noisy steps' edges enter the fit too, at 1e-5 of the information in their roll
    assert np.allclose(model.twist, se3.log(se3.inv(truth[0]) @ truth[1]) / DT, atol=1e-5)
    assert model.misfit_deg < 1e-3 and model.weight(1.0, 1.0) > 0.999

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
    model = motion_prior.fit(
        truth, DT * np.arange(KEYS), np.ones(KEYS, bool), np.zeros(KEYS, int), 6, 5, [], 3.0
    )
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
    stamps, segments = DT * np.arange(KEYS), np.zeros(KEYS, int)
    model = motion_prior.fit(truth, stamps, np.ones(KEYS, bool), segments, 6, 5, [], 3.0)
    assert model is not None
    print(f"misfit {model.misfit_deg:.2f} deg, weight {model.weight(1.0, 10.0):.3f}")
    assert model.weight(1.0, 10.0) < 0.2
    assert model.weight(1.0, 0.5 * model.misfit_deg) == 0.0  # beyond the bound: no prior
    # too few well-observed steps: no fit at all
    few = np.arange(KEYS) < 3
    assert motion_prior.fit(truth, stamps, few, segments, 6, 5, [], 3.0) is None


def test_the_fit_to_the_edges_ignores_the_poses_weak_roll() -> None:
    truth = constant_spin()
    # a roll drift on every step, its weak direction turning from step to step
    graph = chained_graph(truth, seed=2, roll_deg=0.5, noisy_from=0, turning=True)
    eta = se3.log(se3.inv(truth[0]) @ truth[1]) / DT
    everyone = np.ones(KEYS, bool)  # every key frame passes the self test
    model = fitted(graph, everyone)
    assert model is not None
    stamps, steps = DT * np.arange(KEYS), []
    for k in range(KEYS - 1):  # what the poses' steps alone say (the fit's start)
        steps.append(se3.log(se3.inv(poses_of(graph)[k]) @ poses_of(graph)[k + 1]) / DT)
    start = np.median(np.array(steps), axis=0)
    err_start = np.degrees(np.linalg.norm(start[3:] - eta[3:]))
    err_fit = np.degrees(np.linalg.norm(model.twist[3:] - eta[3:]))
    print(f"rotation rate error: steps' median {err_start:.4f}, edges {err_fit:.5f} deg/s")
    assert err_start > 0.05  # the roll drift biases the median of the steps
    assert err_fit < 0.01 * err_start
    assert np.allclose(motion_prior.fit_edges(start, stamps, []), start)  # no edge: the start


def test_the_fit_to_the_edges_takes_edges_without_information_in_some_directions() -> None:
    """An edge may constrain only some directions (an anchored edge's weak ones): it still
    counts there, where a Cholesky root of its information would refuse the whole fit."""
    truth = constant_spin()
    eta = se3.log(se3.inv(truth[0]) @ truth[1]) / DT
    stamps = DT * np.arange(3)
    step = se3.inv(truth[0]) @ truth[1]  # T_target_source of the step 0 -> 1
    roll_only = np.zeros((6, 6))
    roll_only[2, 2] = 5.0  # Open3D order: rz only
    edges = [(1, 0, step, np.diag(STRONG)), (2, 1, step, roll_only)]
    fitted_twist = motion_prior.fit_edges(eta + 1e-3, stamps, edges)
    assert np.allclose(fitted_twist, eta, atol=1e-6)


def sphere_graph(truth: list[np.ndarray], seed: int) -> registration.PoseGraph:
    """Odometry edges of `truth` whose first half observes no rotation (information 1e-9 of
    the strong one there, as on the bare sphere) and turns 1 deg off a step about each axis;
    a second half exact."""
    rng = np.random.default_rng(seed)

    def noisy(k: int) -> tuple[np.ndarray, np.ndarray] | None:
        if k >= KEYS // 2:
            return None
        turn = np.concatenate([np.zeros(3), np.radians(rng.normal(0, 1, 3))])
        return turn, np.array([1e-9, 1e-9, 1e-9, 1, 1, 1])

    return chained(truth, noisy)


def wrong_pairs(truth: list[np.ndarray]) -> list[motion_prior.Edge]:
    """Certain edges 8 key frames apart among the observed ones, 29 deg off (rx 0.5 rad), as
    the sphere's refinement pairs are where the stub is in view."""
    off = se3.exp(np.array([0, 0, 0, 0.5, 0, 0]))
    return [
        (t + 8, t, se3.inv(truth[t]) @ truth[t + 8] @ off, np.diag(STRONG))
        for t in range(KEYS // 2, KEYS - 8)
    ]


def test_the_model_carries_key_frames_that_observe_no_rotation() -> None:
    truth = constant_spin()
    graph = sphere_graph(truth, seed=3)
    stamps, segments = DT * np.arange(KEYS), np.zeros(KEYS, int)
    free = np.arange(KEYS) <= KEYS // 2  # the first half's clouds constrain no rotation
    eta = se3.log(se3.inv(truth[0]) @ truth[1]) / DT
    edges = edges_of(graph) + wrong_pairs(truth)
    model = motion_prior.fit(poses_of(graph), stamps, ~free, segments, 6, 5, edges, 3.0)
    assert model is not None
    # the wrong pairs are gated out: fitted to every edge, the twist follows them
    assert np.allclose(model.twist, eta, atol=1e-6)
    misled = motion_prior.fit(poses_of(graph), stamps, ~free, segments, 6, 5, edges, None)
    assert misled is not None and not np.allclose(misled.twist, eta, atol=1e-3)
    axis = -eta[3:] / np.linalg.norm(eta[3:])  # the target spins the other way round
    assert np.allclose(model.summary()["spin_axis_camera"], axis, atol=1e-4)
    assert motion_prior.weight(model, free, 1.0, 1.0) == 1.0  # whatever the misfit
    assert motion_prior.inferred(free, stamps, model) == [
        {"keyframes": KEYS // 2 + 1, "from_s": 0.0, "to_s": 12.0, "from_deg": 0.0, "to_deg": 120.0}
    ]

    def claim(s: int, t: int, T: np.ndarray) -> np.ndarray | None:
        if not (free[s] or free[t]):
            return None
        return np.diag(1000 * STRONG * np.array([1e-9, 1e-9, 1e-9, 0, 0, 0]) + 1e-2)

    before = rotation_error_deg(truth[: KEYS // 2], poses_of(graph)[: KEYS // 2])
    motion_prior.add_edges(graph, model, stamps, segments, 6, claim)
    optimise(graph)
    after = rotation_error_deg(truth[: KEYS // 2], poses_of(graph)[: KEYS // 2])
    print(f"unobserved key frames' largest rotation error {before:.2f} -> {after:.3f} deg")
    assert before > 5.0  # 1 deg a step about each axis adds up
    assert after < 0.01 * before


def test_a_tumble_seen_all_along_gets_no_constant_spin() -> None:
    truth = precessing()
    stamps, segments = DT * np.arange(KEYS), np.zeros(KEYS, int)
    model = motion_prior.fit(truth, stamps, np.ones(KEYS, bool), segments, 6, 5, [], 3.0)
    assert model is not None
    observed = np.zeros(KEYS, bool)  # no key frame lacks rotation: the misfit decides
    assert motion_prior.weight(model, observed, 1.0, 1.0) == 0.0
    assert motion_prior.inferred(observed, stamps, model) == []
