"""Pose graph and key-frame TSDF on a fast-spinning scenario with a drifting odometry.

The scenario spins at 24 deg/s for one revolution (225 frames, 1.6 deg a frame), box-filtered.
The "tracker" is ground truth with a constant per-frame bias (about 0.6 mm and 0.03 deg a
frame), so the odometry drifts like a frame-to-frame tracker, and the test does not depend on
any tracker's tuning. Figures measured when it was written: odometry end drift 197 mm /
1.46 deg, ATE 40 mm; with the pose graph (final trajectory) end drift 3.2 mm / 0.08 deg, ATE
4.3 mm, 57 key frames, 9 loops; key-frame mesh to target median 1.1 mm, p95 5.6 mm,
completeness 0.63 (drifted poses: median 32 mm, p95 107 mm, completeness 0.25). Tolerances
are about 2x these.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import metrics, se3
from rvdslam.nodes.lib.messages import Pose, PosedFrame
from rvdslam.nodes.mappers.keyframe_tsdf import KeyframeTsdf
from rvdslam.nodes.trackers.pose_graph import KeyFrame, PoseGraph

SPIN_DPS = 24.0
FRAMES = 225  # one revolution at 15 Hz
BIAS = se3.exp(np.array([4e-4, -3e-4, 3e-4, 3e-4, 4e-4, -2e-4]))  # odometry error per frame


@pytest.fixture(scope="module")
def run() -> dict:
    """Render the revolution, drift the odometry, run the pose graph and the mapper."""
    scenario = Scenario(spin_rate_dps=SPIN_DPS, frames=FRAMES)
    box = BoxFilter(u_min=40, u_max=450, v_min=100, v_max=380, z_max=2.3)
    graph = PoseGraph()
    mapper = KeyframeTsdf(voxel_size=0.005, weight_threshold=2.0)
    drifted = KeyframeTsdf(voxel_size=0.005, weight_threshold=2.0)
    gt, odom, live, keyframe_poses = [], [], [], []
    T_odom = np.eye(4)
    for i in range(FRAMES):
        frame = box.process("frames", scenario.frame(i))["frames"]
        if i:
            T_odom = T_odom @ se3.inv(gt[-1]) @ frame.gt_pose @ BIAS
        if i == 0:
            frame0 = frame
        gt.append(frame.gt_pose)
        odom.append(T_odom)
        posed = PosedFrame(
            **{f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}, pose=T_odom
        )
        for port, msg in graph.process("frames", posed):
            if port == "poses":
                live.append(msg.T)
            elif port == "keyframes":
                mapper.process("keyframes", msg)
                drifted.process("keyframes", posed if msg.seq == i else msg)
            elif port == "keyframe_poses":
                keyframe_poses.append(msg)
                mapper.process("poses", msg)
    final = []
    for port, msg in graph.finish():  # the last frame may become a key frame here
        if port == "trajectory":
            final.append(msg)
        elif port == "keyframes":
            mapper.process("keyframes", msg)
        elif port == "keyframe_poses":
            keyframe_poses.append(msg)
            mapper.process("poses", msg)
    mesh = [m for port, m in mapper.finish() if port == "mesh"][-1]
    mesh_drifted = [m for port, m in drifted.finish() if port == "mesh"][-1]
    return {
        "scenario": scenario,
        "frame0": frame0,
        "graph": graph,
        "mapper": mapper,
        "gt": np.array(gt),
        "odom": np.array(odom),
        "live": np.array(live),
        "final": np.array([p.T for p in final]),
        "final_msgs": final,
        "keyframe_poses": keyframe_poses,
        "mesh": mesh,
        "mesh_drifted": mesh_drifted,
    }


def errors(gt: np.ndarray, est: np.ndarray) -> tuple[float, float, float]:
    """ATE RMSE [m], end drift [m] and [deg]."""
    drift = metrics.end_drift(gt, est)
    return metrics.ate(gt, est, "se3").trans_m.rmse, drift.trans_m, drift.rot_deg


def test_loops_cut_drift_and_ate(run: dict) -> None:
    ate0, dt0, dr0 = errors(run["gt"], run["odom"])
    ate1, dt1, dr1 = errors(run["gt"], run["final"])
    _, dt_live, dr_live = errors(run["gt"], run["live"])
    print(f"odometry ATE {ate0 * 1e3:.1f} mm drift {dt0 * 1e3:.1f} mm {dr0:.2f} deg")
    print(f"graph    ATE {ate1 * 1e3:.1f} mm drift {dt1 * 1e3:.1f} mm {dr1:.2f} deg")
    print(f"live     drift {dt_live * 1e3:.1f} mm {dr_live:.2f} deg", run["graph"].summary())
    assert dt0 > 0.1 and dr0 > 1.0  # the odometry really drifts
    assert ate1 < 0.008 and ate1 < ate0 / 5
    assert dt1 < 0.005 and dr1 < 0.2
    assert dt_live < 0.005 and dr_live < 0.2  # the last live pose is corrected too
    s = run["graph"].summary()
    assert s["loops_kept"] >= 3 and s["optimisations"] >= 1
    assert 40 <= s["keyframes"] <= 90  # about one per 5 deg
    # one corrected pose per frame, in order, with the ground truth passed through
    assert [p.seq for p in run["final_msgs"]] == list(range(FRAMES))
    assert all(p.gt_pose is not None for p in run["final_msgs"])
    assert {p.seq for p in run["keyframe_poses"]} == {k.seq for k in run["graph"].keyframes}


def test_wrong_candidate_and_rotated_copy_are_rejected(run: dict) -> None:
    graph: PoseGraph = run["graph"]
    kfs = graph.keyframes
    a = kfs[0]
    side = min(kfs, key=lambda k: abs(k.travel_deg - 90.0))  # a quarter turn away
    # deliberately wrong candidate: claim the other side is where the first key frame is
    wrong = graph.align(side, a, np.eye(4), graph.params.loop_max_dist)
    print("wrong side", wrong)
    assert not wrong.accepted
    # a rotated copy: the first key frame's depth turned by 180 deg in the image
    f0 = run["frame0"]
    frame = f0.replace(
        depth=np.ascontiguousarray(np.rot90(f0.depth, 2)),
        color=np.ascontiguousarray(np.rot90(f0.color, 2)),
    )
    cloud = graph.cloud_of(frame)
    copy = KeyFrame(-1, 0, 0.0, None, a.T_odom, cloud, a.travel_deg)
    rotated = graph.align(copy, a, np.eye(4), graph.params.loop_max_dist)
    print("rotated copy", rotated)
    assert not rotated.accepted
    # a true loop candidate from the prediction is accepted
    true = graph.align(
        kfs[-1],
        a,
        se3.inv(graph.node_pose(0)) @ graph.node_pose(kfs[-1].index),
        graph.params.loop_max_dist,
    )
    assert true.accepted


def test_optimiser_prunes_a_false_loop_edge(run: dict) -> None:
    """A false loop forced into the graph is pruned by the optimiser; the poses stay good."""
    import open3d as o3d

    graph: PoseGraph = run["graph"]
    before = np.array([graph.node_pose(k.index) for k in graph.keyframes])
    side = min(graph.keyframes, key=lambda k: abs(k.travel_deg - 90.0))
    info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(
        side.cloud, graph.keyframes[0].cloud, 0.02, np.eye(4)
    )
    graph.graph.edges.append(
        o3d.pipelines.registration.PoseGraphEdge(side.index, 0, np.eye(4), info, uncertain=True)
    )
    graph.loops.append((side.index, 0))
    graph._optimise()
    after = np.array([graph.node_pose(k.index) for k in graph.keyframes])
    assert (side.index, 0) not in graph.loops and graph.loops_pruned >= 1
    moved = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=1).max()
    print("pruned", graph.loops_pruned, "max key-frame move", moved)
    assert moved < 0.003


def test_keyframe_mesh_is_one_consistent_surface(run: dict) -> None:
    target = run["scenario"].target_in_map()
    gv, gtri = np.asarray(target.vertices), np.asarray(target.triangles)
    good = metrics.reconstruction(run["mesh"].vertices, run["mesh"].triangles, gv, gtri)
    bad = metrics.reconstruction(
        run["mesh_drifted"].vertices, run["mesh_drifted"].triangles, gv, gtri
    )
    print("corrected", good)
    print("drifted", bad)
    assert good.accuracy_median_m < 0.003 and good.accuracy_p95_m < 0.012
    assert bad.accuracy_p95_m > 2 * good.accuracy_p95_m
    assert good.completeness > bad.completeness
    s = run["mapper"].summary()
    assert s["rebuilds"] >= 1 and s["keyframes"] == run["graph"].summary()["keyframes"]


def test_keyframe_tsdf_takes_a_correction_before_its_key_frame() -> None:
    """Ports are separate links: a pose may arrive before its key frame."""
    mapper = KeyframeTsdf(voxel_size=0.01, weight_threshold=0.5)
    depth = np.full((48, 64), 1000, np.uint16)
    kf = PosedFrame(seq=5, depth=depth, fx=50.0, fy=50.0, cx=32.0, cy=24.0, pose=np.eye(4))
    T = se3.make(t=[0.0, 0.0, 0.1])
    mapper.process("poses", Pose(seq=5, T=T))
    mapper.process("keyframes", kf)
    np.testing.assert_array_equal(mapper.keyframes[5].pose, T)
    mapper.process("poses", Pose(seq=5, T=np.eye(4)))
    assert mapper.dirty
    mesh = [m for p, m in mapper.finish() if p == "mesh"][0]
    assert mapper.rebuilds == 1 and len(mesh.vertices) > 0
    np.testing.assert_allclose(np.median(mesh.vertices[:, 2]), 1.0, atol=0.01)


def _loop_pair(scenario: Scenario, graph: PoseGraph, old: int, new: int, T_odom_new: np.ndarray):
    """Key frames of frames `old` and `new` (`new` with odometry pose `T_odom_new`, half a
    turn or more of travel later) in a fresh graph: what `verify_loop` needs."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    fa, fb = scenario.frame(old), scenario.frame(new)
    travel = 360.0 * (new - old) / FRAMES
    a = KeyFrame(0, old, fa.stamp, fa.gt_pose, fa.gt_pose, graph.cloud_of(fa), 0.0)
    b = KeyFrame(1, new, fb.stamp, fb.gt_pose, T_odom_new, graph.cloud_of(fb), travel)
    graph.keyframes, graph.graph = [a, b], reg.PoseGraph()
    for T in (fa.gt_pose, T_odom_new):
        graph.graph.nodes.append(reg.PoseGraphNode(T))
    return a, b, fb.gt_pose


def _assert_true_loop_accepted(scenario: Scenario, graph: PoseGraph, label: str) -> None:
    """The view a revolution after frame 0, from the true prediction, is accepted as a loop
    and its alignment is within 1 deg of the truth."""
    a, b, truth = _loop_pair(scenario, graph, 0, FRAMES, scenario.frame(FRAMES).gt_pose)
    true, evidence = graph.verify_loop(b, a)
    print(label, evidence)
    assert true.accepted, evidence
    error = se3.inv(se3.inv(a.T_odom) @ truth) @ true.T_target_source
    assert np.degrees(se3.rotation_angle(error)) < 1.0


def test_symmetric_false_loop_refused_true_loop_accepted() -> None:
    """Issue 12: on a near-symmetric body fitness and RMSE do not tell a false loop from a
    true one. The upper stage (flat spin, 24 deg/s, no lab): a view matched against the
    view half a turn earlier, its end-over-end near-mirror, with odometry that thinks they
    are one view (measured: fitness 0.82, RMSE 6.3 mm, a 7.6 deg correction, conditioning
    3.7e-3: it passed every old test, 180 deg wrong) is refused as ambiguous, while the same
    view matched a revolution later is accepted (fitness 0.998, RMSE 3.6 mm, 0.26 deg)."""
    scenario = Scenario(target="upper_stage", background=False, spin_rate_dps=SPIN_DPS)
    graph = PoseGraph()
    half = scenario.frame(FRAMES // 2).gt_pose
    a, b, _ = _loop_pair(scenario, graph, FRAMES // 2, FRAMES, half)
    false, evidence = graph.verify_loop(b, a)
    print("false", evidence)
    assert not false.accepted and false.reason.startswith("ambiguous")
    assert evidence["rival_deg"] > 170  # the other answer is the truth, half a turn away
    _assert_true_loop_accepted(scenario, graph, "true")


def test_never_worse_than_its_odometry_on_the_stage_at_high_spin() -> None:
    """The upper stage (near-symmetric, its end-over-end mirror half a turn away) at 60 deg/s
    over 1.1 revolutions, half resolution, odometry = ground truth with a per-frame bias
    (1.2 mm and 0.11 deg a frame, mostly roll): every accepted loop must be right (within
    2 deg of the truth; issue 12: 65 of 101 were wrong by more) and the final trajectory no
    worse than the odometry it was given. Measured: odometry ATE 45 mm, end 154 mm / 5.1 deg;
    graph 20 mm, 7.8 mm / 0.73 deg; 17 loop checks, 5 accepted (all right), 12 refused."""
    half = {"width": 256, "height": 212, "fx": 183.1, "fy": 183.1, "cx": 129.85, "cy": 101.1}
    scenario = Scenario(
        target="upper_stage", background=False, spin_rate_dps=60.0, duration_deg=400, **half
    )
    bias = se3.exp(np.array([8e-4, -6e-4, 6e-4, 2e-4, 3e-4, -1.9e-3]))
    graph = PoseGraph()
    gt, odom = [], []
    for i in range(scenario.n_frames):
        frame = scenario.frame(i)
        T = odom[-1] @ se3.inv(gt[-1]) @ frame.gt_pose @ bias if i else np.eye(4)
        gt.append(frame.gt_pose)
        odom.append(T)
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
        graph.process("frames", PosedFrame(**fields, pose=T))
    final = np.array([m.T for port, m in graph.finish() if port == "trajectory"])
    gt, odom = np.array(gt), np.array(odom)
    before, after = errors(gt, odom), errors(gt, final)
    summary = graph.summary()
    print("odometry", before, "graph", after, {k: v for k, v in summary.items() if "loop" in k})
    for loop in summary["loop_log"]:
        if loop["accepted"] and "reverted" not in loop:
            i, j = loop["seq"], loop["matched_seq"]
            T_true = se3.inv(gt[j]) @ gt[i]
            T_graph = se3.inv(final[j]) @ final[i]
            assert np.degrees(se3.rotation_angle(se3.inv(T_true) @ T_graph)) < 2.0, loop
    assert after[0] <= before[0] and after[2] <= before[2]


@pytest.mark.parametrize("offset", [FRAMES // 4, FRAMES // 2])
def test_false_loop_on_the_sphere_refused_true_loop_on_box_wing_accepted(offset: int) -> None:
    """The sphere looks alike from everywhere: a view matched against one a quarter or half
    a turn away, with odometry that thinks they are one view, must be refused (issue 12:
    the model tracker's pose graph accepted 137 loops there); the box-wing's loop a
    revolution later, from the true prediction, is accepted and right."""
    sphere = Scenario(target="sphere", background=False, spin_rate_dps=SPIN_DPS)
    graph = PoseGraph()
    a, b, _ = _loop_pair(
        sphere, graph, FRAMES - offset, FRAMES, sphere.frame(FRAMES - offset).gt_pose
    )
    false, evidence = graph.verify_loop(b, a)
    print("sphere", evidence)
    assert not false.accepted, evidence
    box_wing = Scenario(target="box_wing", background=False, spin_rate_dps=SPIN_DPS)
    _assert_true_loop_accepted(box_wing, graph, "box_wing")


def test_never_worse_than_its_odometry_on_real_frames(redkitchen) -> None:
    """redkitchen-50 (real 640x480 Kinect frames, hand-held): DIFODO, then the pose graph.
    Its trajectory must be no worse than the odometry it was given (measured: odometry ATE
    12.7 mm, end 52.3 mm / 2.70 deg; graph 8.4 mm, 39.4 mm / 2.24 deg, 8 key frames), and its
    CPU rate is in the summary (19.7 Hz a frame on the calling thread at load 4.6)."""
    from rvdslam.nodes.drivers.tum_reader import TumReader
    from rvdslam.nodes.trackers.difodo import Difodo

    tracker, graph = Difodo(), PoseGraph()
    gt, odom = [], []
    for event in TumReader(path=str(redkitchen)).generate():
        posed = dict(tracker.process("frames", event["frames"]))["frames"]
        gt.append(posed.gt_pose)
        odom.append(posed.pose)
        graph.process("frames", posed)
    final = np.array([m.T for port, m in graph.finish() if port == "trajectory"])
    before, after = errors(np.array(gt), np.array(odom)), errors(np.array(gt), final)
    summary = graph.summary()
    print("odometry", before, "graph", after, summary["keyframes"], summary["cpu_rate_hz"])
    assert len(final) == len(gt) == 50
    assert after[0] <= before[0] and after[1] <= before[1] and after[2] <= before[2]
    assert summary["cpu_rate_hz"] > 0


def test_a_rolled_back_graph_has_every_edge_back_even_after_pruning() -> None:
    """What loops taken back (and the end-of-stream post-check) restore: the graph as saved,
    with the edges an optimisation pruned meanwhile, the poses and the loop list. (Taking loops
    back used to cut the edge list to its old length: after a pruned older edge that kept a
    new loop and lost an old edge.)"""
    import open3d as o3d

    from rvdslam.nodes.trackers.pose_graph import Snapshot

    reg = o3d.pipelines.registration
    node = PoseGraph()
    node.setup()
    cloud = o3d.geometry.PointCloud()
    for i in range(4):
        node.graph.nodes.append(reg.PoseGraphNode(se3.make(t=[0.1 * i, 0.0, 0.0])))
        node.keyframes.append(KeyFrame(i, i, float(i), None, np.eye(4), cloud, 10.0 * i))
    for i in range(3):
        node.graph.edges.append(reg.PoseGraphEdge(i + 1, i, se3.make(t=[0.1, 0.0, 0.0])))
    node.graph.edges.append(reg.PoseGraphEdge(3, 1, se3.make(t=[0.2, 0, 0]), uncertain=True))
    node.loops = [(3, 1)]
    saved: Snapshot = node._snapshot()
    # what an optimisation with a new loop and pruning leaves: the old loop gone, a new one in
    node.graph.edges.clear()
    for i in range(3):
        node.graph.edges.append(reg.PoseGraphEdge(i + 1, i, se3.make(t=[0.1, 0.0, 0.0])))
    node.graph.edges.append(reg.PoseGraphEdge(3, 0, se3.make(t=[0.5, 0, 0]), uncertain=True))
    node.graph.nodes[2].pose = se3.make(t=[9.0, 0.0, 0.0])
    node.loops, node.loops_pruned = [(3, 0)], 1
    node._roll_back(saved)
    pairs = [(e.source_node_id, e.target_node_id) for e in node.graph.edges]
    assert pairs == [(1, 0), (2, 1), (3, 2), (3, 1)]
    np.testing.assert_allclose(np.array(node.graph.edges[3].transformation)[0, 3], 0.2)
    np.testing.assert_allclose(np.array(node.graph.nodes[2].pose)[0, 3], 0.2)
    assert node.loops == [(3, 1)] and node.loops_pruned == 0
