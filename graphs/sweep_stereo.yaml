# Stereo against time-of-flight depth (issue 14.6) on the same trajectory: DIFODO on the
# Kinect-model depth and on SGBM depth of a stereo pair (baseline 6 cm, and a ZED's 12 cm),
# under the lab lamp and the low sun from the left; 20 deg arc of the reference scenario.
#   rvdslam sweep graphs/sweep_stereo.yaml
name: stereo
graph: stereo.yaml
set:
  - camera.duration_deg=20
grid:
  camera.lighting: [lab, sun_left]
  camera.stereo_baseline_m: [0.06, 0.12]
metrics:
  - eval_tof.ate_rmse_m
  - eval_stereo.ate_rmse_m
  - eval_tof.drift_rot_deg
  - eval_stereo.drift_rot_deg
  - stereo.last_valid_fraction
