# Every tracker on the same recording: the shipped 60-frame arc recordings/scenario-arc (8 deg/s,
# ground truth attached by the reader). Trajectory metrics and rates only: the evaluator's
# gt_mesh is a path in the run folder, which a replay does not have.
#   rvdslam sweep graphs/sweep_trackers.yaml
name: trackers
graph: default.yaml
set:
  - camera.type=tum_reader
  - camera.path=recordings/scenario-arc
  - eval.gt_mesh=
grid:
  tracker.type: [difodo, kiss_icp, rgbd_odometry]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_trans_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
