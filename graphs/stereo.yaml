# Stereo against time-of-flight depth on the same trajectory (issue 14.6): the scenario renders
# the Kinect-model depth and, with `stereo_baseline_m`, a ZED-like stereo pair (12 cm baseline)
# from the same camera; `stereo_depth` (OpenCV SGBM) turns the pair into depth. DIFODO tracks
# both, each evaluated against the same ground truth (metrics_tof.json, metrics_stereo.json).
#   rvdslam run graphs/stereo.yaml
#   rvdslam run graphs/stereo.yaml --set camera.lighting=sun_left
name: stereo
mode: lossless
nodes:
  camera:
    type: scenario
    params: {spin_rate_dps: 2.0, lighting: lab, duration_deg: 20, stereo_baseline_m: 0.12}
  stereo:
    type: stereo_depth
    inputs: {pairs: camera/stereo}
    params: {num_disparities: 64, block_size: 5}
  box_tof:
    type: box_filter
    inputs: {frames: camera/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  box_stereo:
    type: box_filter
    inputs: {frames: stereo/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  tracker_tof:
    type: difodo
    inputs: {frames: box_tof/frames}
  tracker_stereo:
    type: difodo
    inputs: {frames: box_stereo/frames}
  eval_tof:
    type: evaluator
    inputs: {poses: tracker_tof/poses}
    params: {path: metrics_tof.json}
  eval_stereo:
    type: evaluator
    inputs: {poses: tracker_stereo/poses}
    params: {path: metrics_stereo.json}
