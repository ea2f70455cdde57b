"""Every tracker on the reference scenario: 2 deg/s, a quarter revolution (675 frames), box filter.

Tolerances are about 1.5x what was measured (closing note of the trackers issue); the
figures show the ordering the README reports: frame to frame DIFODO drifts, KISS-ICP and
dense RGB-D odometry less, frame-to-model tracking least.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import read_summary, rvdslam, write_graph

GRAPH = """\
name: quarter
nodes:
  camera: {type: scenario, params: {spin_rate_dps: 2.0, duration_deg: 90}}
  box: {type: box_filter, inputs: {frames: camera/frames}, params: {v_max: 380}}
  tracker: {type: difodo, inputs: {frames: box/frames}}
  eval: {type: evaluator, inputs: {poses: tracker/poses}}
"""

# tracker: (ATE [m], RPE per frame [m], end drift [deg]) limits; measured 79/1.3/4.5 (difodo
# 29/1.2/3.9 since its occlusion slope 8 and 3 levels at 512x424),
# 12.4/10.5/1.57, 5.7/2.1/1.06 and 3.3/1.9/0.41 (mm, mm, deg)
LIMITS = {
    "difodo": (0.12, 0.002, 7.0),
    "kiss_icp": (0.019, 0.016, 2.4),
    "rgbd_odometry": (0.009, 0.0032, 1.6),
    "model_tracker": (0.005, 0.003, 0.7),
}


@pytest.mark.parametrize("tracker", list(LIMITS))
def test_tracker_on_a_quarter_revolution(tmp_path: Path, tracker: str) -> None:
    out = tmp_path / "run"
    g = write_graph(tmp_path, GRAPH)
    res = rvdslam("run", str(g), "--set", f"tracker.type={tracker}", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    s = read_summary(out)
    m = s["metrics"]["eval"]
    print(tracker, {k: m[k] for k in ("ate_rmse_m", "rpe_frame_trans_rmse_m", "drift_rot_deg")})
    assert s["nodes"]["camera"]["out"] == 675
    assert m["lost_fraction"] == 0.0
    ate, rpe, drift = LIMITS[tracker]
    assert m["ate_rmse_m"] < ate
    assert m["rpe_frame_trans_rmse_m"] < rpe
    assert m["drift_rot_deg"] < drift
