# Lighting (requirement 1-11): the lab lamp, the sun behind the sensor, the sun from the left,
# for a depth-only tracker (DIFODO) and a colour-using one (Open3D RGB-D odometry, Hybrid:
# depth and intensity). 90 deg arc of the reference scenario (675 frames per point).
#   rvdslam sweep graphs/sweep_lighting.yaml
name: lighting
graph: default.yaml
set:
  - camera.duration_deg=90
grid:
  camera.lighting: [lab, sun_behind, sun_left]
  tracker.type: [difodo, rgbd_odometry]
metrics:
  - eval.ate_rmse_m
  - eval.drift_rot_deg
  - eval.lost_fraction
  - eval.completeness
  - tracker.busy_hz
