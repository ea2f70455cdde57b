"""The pose graph's global refinement at the end of the stream (`nodes/lib/graph_refinement.py`)

One revolution at 54 deg/s (100 frames), box-filtered, the odometry ground truth with a
constant per-frame bias and a per-frame jitter (a tracker whose errors do not all add up), run
through two pose graphs on the same frames, refinement off and on; the first then refines
its graph too, which must give the second's poses exactly. Figures when
written (ATE of the key frames / of every frame): off 3.15 / 3.32 mm, on 1.76 / 1.68 mm
(135 pairs, 2.0 s of CPU for the refinement); 27 s of CPU for the file at load 25.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import graph_refinement, metrics, se3
from rvdslam.nodes.lib.messages import PosedFrame
from rvdslam.nodes.trackers.pose_graph import PoseGraph

FRAMES = 100
BIAS = se3.exp(np.array([4e-4, -3e-4, 3e-4, 3e-4, 4e-4, -2e-4]))


@pytest.fixture(scope="module")
def runs() -> dict:
    scenario = Scenario(spin_rate_dps=54.0, frames=FRAMES)
    box = BoxFilter(u_min=40, u_max=450, v_min=100, v_max=380, z_max=2.3)
    graphs = {"off": PoseGraph(refine_graph=False, motion_prior=False), "on": PoseGraph()}
    rng = np.random.default_rng(0)
    gt, T_odom, prev = [], np.eye(4), None
    for i in range(FRAMES):
        frame = box.process("frames", scenario.frame(i))["frames"]
        if prev is not None:
            T_odom = T_odom @ se3.inv(prev) @ frame.gt_pose @ BIAS
        prev = frame.gt_pose
        gt.append(frame.gt_pose)
        jitter = se3.exp(np.concatenate([rng.normal(0, 1e-3, 3), rng.normal(0, 3e-3, 3)]))
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
        posed = PosedFrame(**fields, pose=T_odom @ jitter)
        for g in graphs.values():
            g.process("frames", posed)
    out = {"gt": np.array(gt)}
    for name, g in graphs.items():
        out[name] = np.array([m.T for port, m in g.finish() if port == "trajectory"])
        out[name + "_graph"] = g
    return out


def key_frame_ate(graph: PoseGraph, gt: np.ndarray) -> float:
    seqs = [k.seq for k in graph.keyframes]
    poses = np.array([graph.node_pose(k.index) for k in graph.keyframes])
    return metrics.ate(gt[seqs], poses).trans_m.rmse


def test_refinement_brings_the_key_frames_and_the_trajectory_closer(runs: dict) -> None:
    gt = runs["gt"]
    off, on = runs["off_graph"], runs["on_graph"]
    kf_off, kf_on = key_frame_ate(off, gt), key_frame_ate(on, gt)
    ate_off, ate_on = (metrics.ate(gt, runs[n]).trans_m.rmse for n in ("off", "on"))
    print(f"key frames {kf_off * 1e3:.2f} -> {kf_on * 1e3:.2f} mm, all frames "
          f"{ate_off * 1e3:.2f} -> {ate_on * 1e3:.2f} mm", on.summary()["refinement"])  # fmt: skip
    assert off.summary()["refinement"] is None and off.loops
    s = on.summary()["refinement"]
    assert s["accepted"][0] > len(on.keyframes)  # more than one pair per key frame
    assert kf_on < 0.8 * kf_off
    assert ate_on < 0.8 * ate_off


def test_refinement_is_deterministic(runs: dict) -> None:
    off, on = runs["off_graph"], runs["on_graph"]
    off._checked(off._refine)  # the same graph as `on` had before its refinement
    off._checked(off._motion_prior)  # and the prior after it, as `finish` does
    assert off.refinement is not None and off.prior is not None and on.prior is not None
    assert {**off.prior, "cpu_s": 0} == {**on.prior, "cpu_s": 0}  # all but its cost
    assert all(np.array_equal(off.node_pose(k.index), on.node_pose(k.index)) for k in on.keyframes)


def test_between_key_frames_follows_the_geodesic_by_time() -> None:
    A, B = np.eye(4), se3.exp(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.2]))
    stamps = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    before, a, mid, b, after = graph_refinement.between_key_frames(
        stamps, np.array([1.0, 3.0]), [A, B]
    )
    assert before is None and after is None  # outside the key frames: kept as they were
    assert a is not None and np.allclose(a, A)
    assert b is not None and np.allclose(b, B)
    assert mid is not None and np.allclose(se3.log(mid), 0.5 * se3.log(B))


def test_the_post_check_takes_back_a_change_that_bends_a_checked_edge() -> None:
    """`PoseGraph._checked`: a change of the graph that bends a checked odometry edge beyond
    `loop_agree_deg` (5 deg about x, a box's well-constrained direction) is taken back, poses
    and edges; one within it (1 deg) is kept."""
    import open3d as o3d

    from rvdslam.nodes.lib.edge_information import edge_information
    from rvdslam.nodes.trackers.pose_graph import KeyFrame

    mesh = o3d.geometry.TriangleMesh.create_box(0.5, 0.4, 0.3).translate([-0.25, -0.2, 1.8])
    mesh.compute_triangle_normals()
    cloud = mesh.sample_points_uniformly(3000, use_triangle_normal=True)
    graph = PoseGraph()
    step = se3.exp(np.array([0.02, 0.0, 0.0, 0.0, 0.05, 0.0]))
    info = edge_information(cloud, cloud, 0.02, np.eye(4))
    T = np.eye(4)
    for i in range(3):
        graph.keyframes.append(KeyFrame(i, i, float(i), None, T, cloud, 0.0))
        graph.graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(T))
        if i:
            edge = o3d.pipelines.registration.PoseGraphEdge(i, i - 1, step, info, uncertain=False)
            graph.graph.edges.append(edge)
        T = T @ step
    start = [graph.node_pose(i) for i in range(3)]

    records: list[dict] = []

    def turn(deg: float) -> Callable[[], dict]:
        """A change turning key frame 2 by `deg` about x, with an edge of its own."""

        def change() -> dict:
            rot = se3.exp(np.array([0, 0, 0, np.radians(deg), 0, 0]))
            graph.graph.nodes[2].pose = start[2] @ rot
            graph.graph.edges.append(
                o3d.pipelines.registration.PoseGraphEdge(2, 0, np.eye(4), np.eye(6), False)
            )
            records.append({})
            return records[-1]

        return change

    graph._checked(turn(5.0))
    assert records[-1]["kept"] is False and records[-1]["inconsistency_deg"][1] > 3.0
    assert np.array_equal(graph.node_pose(2), start[2]) and len(graph.graph.edges) == 2
    graph._checked(turn(1.0))
    assert records[-1]["kept"] is True and len(graph.graph.edges) == 3
    assert not np.array_equal(graph.node_pose(2), start[2])


def test_a_refinement_taken_back_gets_neither_the_prior_nor_the_geodesic(monkeypatch) -> None:
    """Both were measured on refined graphs only: when the post-check takes the refinement
    back, `finish` fits no motion prior and keeps the tracker's poses between key frames."""
    graph = PoseGraph()
    graph.setup()
    graph.loops = [(1, 0)]  # a closed loop: the refinement is tried
    changes: list[str] = []

    def taken_back(change) -> bool:
        changes.append(change.__name__)
        return False

    def never(trajectory):
        raise AssertionError("frames put on the geodesic after a refinement taken back")

    monkeypatch.setattr(graph, "_checked", taken_back)
    monkeypatch.setattr(graph, "_between_key_frames", never)
    graph.finish()
    assert changes == ["_refine"]
