# The spin-rate limit (the thesis's chapter 9 question, issue 12 Build 7): the highest spin rate
# each tracker still tracks, per target of the library. Every point covers the same 60 deg arc,
# so faster spins mean fewer frames (90 at 10 deg/s, 5 at 180 deg/s) and more motion per frame
# (0.67 to 12 deg at 15 Hz); the rates go well past where frame-to-frame tracking breaks.
# "Still tracks" = ATE RMSE under 10 mm (0.5 % of the 2 m range) with under 5 % of frames
# lost (bench/spin_limits.py says why no per-frame criterion). The trackers'
# plausibility gate (0.10 m / 10 deg per frame by default) is opened here so that the study
# finds where the alignment fails, not where the gate does: at 180 deg/s the camera, 1.64 m
# from the tilted spin axis, moves 0.34 m and 12 deg per frame.
#   python bench/spin_limits.py                                           # table and plot
#   rvdslam sweep graphs/sweep_spin_rate.yaml                             # 192 runs
#   rvdslam sweep graphs/sweep_spin_rate.yaml --grid camera.target=geo    # one target
#   rvdslam sweep graphs/sweep_spin_rate.yaml --set camera.motion=tumble  # true tumbling
name: spin-rate
graph: default.yaml
set:
  - camera.duration_deg=60
  - tracker.max_jump_m=0.6
  - tracker.max_jump_deg=30
grid:
  camera.spin_rate_dps: [10, 20, 30, 45, 60, 90, 120, 180]
  tracker.type: [difodo, kiss_icp, rgbd_odometry, model_tracker]
  camera.target: [geo, upper_stage, cubesat, box_wing, debris, sphere]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
