# A short arc for bench/sweep.py and the `rvdslam tune` example: 30 frames of the reference
# scenario at 8 deg/s (0.53 deg per frame at 15 Hz), DIFODO, trajectory metrics only (no mapper),
# so a point is mostly one single-threaded tracker.
name: sweep-arc
mode: lossless
nodes:
  camera:
    type: scenario
    params: {spin_rate_dps: 8.0, frames: 30}
  box:
    type: box_filter
    inputs: {frames: camera/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  tracker:
    type: difodo
    inputs: {frames: box/frames}
  eval:
    type: evaluator
    inputs: {poses: tracker/poses}
