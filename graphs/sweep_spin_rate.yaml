# Spin rate 1 to 20 deg/s: the highest rate each tracker still tracks (the thesis's chapter 9
# question). Every point covers the same 30 deg arc, so faster spins mean fewer frames (450 at
# 1 deg/s, 23 at 20 deg/s) and more motion per frame (0.07 to 1.33 deg at 15 Hz).
# "Still tracks" = ATE RMSE under 10 mm (0.5 % of the 2 m range) and under 5 % of frames lost.
#   rvdslam sweep graphs/sweep_spin_rate.yaml
name: spin-rate
graph: default.yaml
set:
  - camera.duration_deg=30
grid:
  camera.spin_rate_dps: [1, 2, 4, 6, 8, 10, 15, 20]
  tracker.type: [difodo, kiss_icp, rgbd_odometry]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.lost_fraction
  - tracker.busy_hz
