# DIFODO's coarse-to-fine pyramid: 3, 4 or 5 levels (the thesis's figure 6-4), on a 90 deg arc
# of the reference scenario (2 deg/s, 15 Hz: 675 frames per point).
#   rvdslam sweep graphs/sweep_difodo_levels.yaml
name: difodo-levels
graph: default.yaml
set:
  - camera.duration_deg=90
grid:
  tracker.ctf_levels: [3, 4, 5]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_trans_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
