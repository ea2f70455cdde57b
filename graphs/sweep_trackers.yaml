# Every tracker on the same recording: the shipped 60-frame arc recordings/scenario-arc (8 deg/s,
# ground truth attached by the reader, the target mesh beside it), frame-to-frame trackers
# against frame-to-model tracking.
#   rvdslam sweep graphs/sweep_trackers.yaml
name: trackers
graph: default.yaml
set:
  - camera.type=tum_reader
  - camera.path=recordings/scenario-arc
  - eval.gt_mesh=recordings/scenario-arc/target.ply
grid:
  tracker.type: [difodo, kiss_icp, rgbd_odometry, model_tracker]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_trans_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - eval.accuracy_median_m
  - eval.completeness
  - tracker.busy_hz
