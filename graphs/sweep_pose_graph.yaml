# Drift reduction with and without the pose graph, per tracker, over one revolution of the
# reference scenario: `eval.*` is the pose graph's final trajectory and key-frame mesh,
# `eval_odometry.*` the tracker alone (bench/pose_graph.py also compares the meshes).
#   rvdslam sweep graphs/sweep_pose_graph.yaml
name: pose_graph
graph: pose_graph.yaml
grid:
  tracker.type: [difodo, kiss_icp]
metrics:
  - eval.ate_rmse_m
  - eval_odometry.ate_rmse_m
  - eval.drift_trans_m
  - eval_odometry.drift_trans_m
  - eval.drift_rot_deg
  - eval_odometry.drift_rot_deg
  - eval.accuracy_median_m
  - eval.completeness
  - graph.loops_kept
  - graph.rate_hz
