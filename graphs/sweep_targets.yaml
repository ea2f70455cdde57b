# Generalisation (issue 12): every tracker, with and without drift reduction, on every target of
# the scenario's library, one full revolution (2 deg/s, 2,700 frames). One run of pose_graph.yaml
# gives both: `eval.*` is the pose graph's final trajectory, `eval_odometry.*` the tracker alone.
# The lab and the box filter are the reference scenario's for every target (all are about 1 m
# across, centred 2 m from the camera; the filter's z_max = 2.3 m cuts what lies more than 0.3 m
# behind the centre, as it cuts the GEO mock-up's far wing).
#   rvdslam sweep graphs/sweep_targets.yaml
#   rvdslam sweep graphs/sweep_targets.yaml --set camera.spin_rate_dps=10       # a quicker turn
#   rvdslam sweep graphs/sweep_targets.yaml --set camera.motion=tumble          # true tumbling
# bench/targets.py runs it (shorter arcs, fewer targets) plus redkitchen-50 and prints the table.
name: targets
graph: pose_graph.yaml
timeout_s: 3600
grid:
  camera.target: [geo, upper_stage, cubesat, box_wing, debris, sphere]
  tracker.type: [difodo, kiss_icp, rgbd_odometry, model_tracker]
metrics:
  - eval_odometry.ate_rmse_m
  - eval_odometry.drift_trans_m
  - eval_odometry.drift_rot_deg
  - eval.ate_rmse_m
  - eval.drift_trans_m
  - eval.drift_rot_deg
  - eval_odometry.lost_fraction
  - eval.accuracy_median_m
  - eval.completeness
  - graph.loops_kept
  - tracker.busy_hz
