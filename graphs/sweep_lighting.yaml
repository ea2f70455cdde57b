# Lighting (requirement 1-11): the lab lamp, the sun behind the sensor, the sun from the left
# (over-exposed), earth albedo, for Open3D's RGB-D odometry depth-only (PointToPlane) and
# colour-using (Hybrid: depth and intensity). 90 deg arc of the reference scenario (675 frames
# per point). Depth-only trackers (difodo, kiss_icp) see the same depth under every preset.
#   rvdslam sweep graphs/sweep_lighting.yaml
name: lighting
graph: default.yaml
set:
  - camera.duration_deg=90
  - tracker.type=rgbd_odometry
grid:
  camera.lighting: [lab, sun_behind, sun_left, earth_albedo]
  tracker.method: [PointToPlane, Hybrid]
metrics:
  - eval.ate_rmse_m
  - eval.drift_rot_deg
  - eval.lost_fraction
  - eval.completeness
  - tracker.busy_hz
