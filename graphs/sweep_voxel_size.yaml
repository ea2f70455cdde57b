# TSDF voxel size 10 / 5 / 3 mm (the thesis's figure 6-5 and table 6-8): mapper rate, mesh
# accuracy and completeness against the mock-up, memory. A full revolution per point (2700
# frames), so the model can be complete: the longest of the shipped studies.
#   rvdslam sweep graphs/sweep_voxel_size.yaml
#   rvdslam sweep graphs/sweep_voxel_size.yaml --set tracker.type=ground_truth   # mapper alone
name: voxel-size
graph: default.yaml
grid:
  mapper.voxel_size: [0.01, 0.005, 0.003]
metrics:
  - mapper.busy_hz
  - eval.accuracy_median_m
  - eval.accuracy_p95_m
  - eval.completeness
  - eval.ate_rmse_m
  - rss_peak_mb
