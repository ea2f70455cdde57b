"""Issue 12: the pose graph never worse than the odometry it was given, on the hardest library
target - the upper stage (near-symmetric, its roll invisible end-on) spinning at 30 deg/s over
one revolution (180 frames), and tumbling at 10 and 20 deg/s (no loop to close), the real
model tracker, the shipped default graph's params (`graphs/default.yaml`: scenario, box
filter, tracker, pose graph).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import metrics
from rvdslam.nodes.trackers.model_tracker import ModelTracker
from rvdslam.nodes.trackers.pose_graph import PoseGraph

DEFAULT = Path(__file__).resolve().parents[1] / "graphs" / "default.yaml"
SPIN_DPS = 30.0


def shipped(node: str) -> dict[str, Any]:
    """The params of `node` in the default graph."""
    return dict(yaml.safe_load(DEFAULT.read_text())["nodes"][node].get("params") or {})


def errors(gt: np.ndarray, est: np.ndarray) -> tuple[float, float, float]:
    """ATE RMSE [m] (SE(3) alignment, as the evaluator), end drift [m] and [deg]."""
    drift = metrics.end_drift(gt, est)
    return metrics.ate(gt, est, "se3").trans_m.rmse, drift.trans_m, drift.rot_deg


def stage_run(
    tracker: Any, graph_params: dict[str, Any], motion: str = "spin", rate_dps: float = SPIN_DPS
) -> dict[str, Any]:
    """One revolution of the upper stage through the box filter, `tracker` and the pose graph."""
    camera = shipped("camera")
    camera.pop("target_path", None)
    camera.update(target="upper_stage", motion=motion, spin_rate_dps=rate_dps, duration_deg=360.0)
    scenario, box = Scenario(**camera), BoxFilter(**shipped("box"))
    graph = PoseGraph(**graph_params)
    gt, odom = [], []
    for i in range(scenario.n_frames):
        posed = dict(tracker.process("frames", box.process("frames", scenario.frame(i))["frames"]))
        frame = posed["frames"]
        assert frame.tracking_ok, f"frame {i} lost"
        gt.append(frame.gt_pose)
        odom.append(frame.pose)
        graph.process("frames", frame)
    final = np.array([m.T for port, m in graph.finish() if port == "trajectory"])
    return {
        "odometry": errors(np.array(gt), np.array(odom)),
        "graph": errors(np.array(gt), final),
        "summary": graph.summary(),
    }


def test_never_worse_than_its_odometry_on_the_spinning_stage() -> None:
    """ATE and end drift (translation and rotation) of the pose graph's final trajectory are
    no worse than the default tracker's own (the frame-to-model tracker). Measured with the
    default graph (chained tracker poses, global refinement and motion prior at the end):
    odometry ATE 49.8 mm, end 19.6 mm / 0.37 deg; graph 2.0 mm, 1.2 mm / 0.04 deg, 11 loops,
    with the motion prior fitted to the edges (b7d7183; 7.0 mm, 5.8 mm / 0.17 deg before it,
    DIFODO's strict arithmetic, 20b8f1d; before that 51.1 mm, 16.3 mm / 0.29 deg against 7.2
    mm, 6.0 mm / 0.17 deg, and 17.1 mm, 1.8 mm / 0.06 deg without the motion prior). Before the
    refinement (bf98ddf's parent) the graph failed it: 24.7 mm, 15.5 mm / 0.44 deg, its
    loops' roll (the stage's weakest direction) 0.2-0.9 deg wrong. RGB-D odometry did not
    hold it then either (ATE 32.3 -> 34.8 mm; end 106 mm / 2.81 deg -> 9.6 mm / 0.28 deg)."""
    run = stage_run(ModelTracker(**shipped("tracker")), shipped("graph"))
    (ate0, dt0, dr0), (ate1, dt1, dr1) = run["odometry"], run["graph"]
    s = run["summary"]
    print(f"odometry ATE {ate0 * 1e3:.1f} mm, end {dt0 * 1e3:.1f} mm / {dr0:.2f} deg;"
          f" graph {ate1 * 1e3:.1f} mm, {dt1 * 1e3:.1f} mm / {dr1:.2f} deg;"
          f" loops kept {s['loops_kept']}, reverted {s['loops_reverted']}")  # fmt: skip
    assert s["loops_kept"] >= 1  # the revolution was closed, not merely left alone
    assert ate1 <= ate0 and dt1 <= dt0 and dr1 <= dr0


@pytest.mark.parametrize("rate_dps", [10.0, 20.0])
def test_never_worse_than_its_odometry_on_the_tumbling_stage(rate_dps: float) -> None:
    """The stage tumbling (torque-free, nutating) at 10 and 20 deg/s: no view comes back within a
    loop candidate's reach, so the graph is the chain of its key-frame steps. ICP's steps are
    the more accurate one by one, but their roll errors add up where the frame-to-model
    tracker's cancel; ICP's corrections of the tracker's steps say so (`step_errors`), and the
    steps keep the tracker's motion where the clouds are weak. Measured (code of 61b497c): odometry
    ATE 28.0 mm, end 49.9 mm / 1.06 deg; graph 25.8 mm, 38.1 mm / 0.81 deg; the steps as they
    were (`cancel_ratio` 0) 67.9 mm, 120.8 mm / 3.80 deg. At 20 deg/s: odometry 35.8 mm, 68.9 mm
    / 1.62 deg; graph 35.0 mm, 55.8 mm / 1.39 deg; 66.8 mm, 153 mm / 4.65 deg with the ratio
    over 8 steps instead of `cancel_horizon` 12 (it read 1.02 there, 0.75 over 12)."""
    run = stage_run(ModelTracker(**shipped("tracker")), shipped("graph"), "tumble", rate_dps)
    (ate0, dt0, dr0), (ate1, dt1, dr1) = run["odometry"], run["graph"]
    s = run["summary"]
    print(f"odometry ATE {ate0 * 1e3:.1f} mm, end {dt0 * 1e3:.1f} mm / {dr0:.2f} deg;"
          f" graph {ate1 * 1e3:.1f} mm, {dt1 * 1e3:.1f} mm / {dr1:.2f} deg;"
          f" loops kept {s['loops_kept']}, tracker steps {s['tracker_steps']}")  # fmt: skip
    assert s["loops_kept"] == 0 and s["tracker_steps"]["applied"]
    assert ate1 <= ate0 and dt1 <= dt0 and dr1 <= dr0
