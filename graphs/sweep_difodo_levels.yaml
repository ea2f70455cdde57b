# DIFODO's settings on the reference scenario (2 deg/s, 15 Hz, box-filtered), 90 deg arc (675
# frames per point): the coarse-to-fine pyramid (3, 4 or 5 levels: the thesis's figure 6-4),
# the pixel step before it (both 'auto' by image width in nodes/trackers/difodo.py) and the
# warp's occlusion test (off, or the default 8). 12 points; for a quick look,
# `bench/difodo_defaults.py` runs such a grid in one process on any TUM folder.
#   rvdslam sweep graphs/sweep_difodo_levels.yaml
#   rvdslam sweep graphs/sweep_difodo_levels.yaml --set camera.duration_deg=30   # shorter arc
name: difodo-levels
graph: default.yaml
set:
  - tracker.type=difodo  # the default graph's tracker is the model tracker
  - camera.duration_deg=90
grid:
  tracker.ctf_levels: [3, 4, 5]
  tracker.downsample: [1, 2]
  tracker.occlusion_slope: [0.0, 8.0]
metrics:
  - eval.ate_rmse_m
  - eval.rpe_frame_trans_rmse_m
  - eval.rpe_frame_rot_rmse_deg
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
