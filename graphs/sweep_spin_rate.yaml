# The spin-rate limit (the thesis's chapter 9 question, issue 12 Build 7): the highest spin rate
# each tracker still tracks, per target of the library. Every point covers the same 60 deg arc,
# so faster spins mean fewer frames (450 at 2 deg/s, 5 at 180 deg/s) and more motion per frame
# (0.13 to 12 deg at 15 Hz); the rates go well past where frame-to-frame tracking breaks.
# "Still tracks" = ATE RMSE under 10 mm (0.5 % of the 2 m range), per-frame rotation error
# under a tenth of the per-frame motion, and under 5 % of frames lost.
#   rvdslam sweep graphs/sweep_spin_rate.yaml                             # 240 runs
#   rvdslam sweep graphs/sweep_spin_rate.yaml --grid camera.target=geo    # one target
#   rvdslam sweep graphs/sweep_spin_rate.yaml --set camera.motion=tumble  # true tumbling
name: spin-rate
graph: default.yaml
set:
  - camera.duration_deg=60
grid:
  camera.spin_rate_dps: [2, 5, 10, 20, 30, 45, 60, 90, 120, 180]
  tracker.type: [difodo, kiss_icp, rgbd_odometry, model_tracker]
  camera.target: [geo, upper_stage, cubesat, box_wing, debris, sphere]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
