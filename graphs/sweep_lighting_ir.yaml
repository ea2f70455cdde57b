# Lighting with infrared as colour (issue 14.5): Open3D's photometric RGB-D odometry
# (Intensity: colour only; add Hybrid to the grid for depth and colour) on the colour image and the active-IR
# image under the four lighting presets, 20 deg arc of the reference scenario (150 frames).
#   rvdslam sweep graphs/sweep_lighting_ir.yaml
name: lighting_ir
graph: ir.yaml
set:
  - camera.duration_deg=20
grid:
  camera.lighting: [lab, sun_behind, sun_left, earth_albedo]
  ir.enabled: [false, true]
  tracker.method: [Intensity]
metrics:
  - eval.ate_rmse_m
  - eval.drift_rot_deg
  - eval.lost_fraction
  - tracker.busy_hz
