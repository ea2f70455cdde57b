# Infrared as colour (issue 14.5): the scenario's active-IR image (lit by the sensor's own
# emitter, so no lighting preset touches it) put into the colour channels for Open3D's
# photometric RGB-D odometry. `ir.enabled: false` tracks the colour image instead.
#   rvdslam run graphs/ir.yaml
#   rvdslam sweep graphs/sweep_lighting_ir.yaml     # colour against IR under every preset
name: ir
mode: lossless
nodes:
  camera:
    type: scenario
    params: {spin_rate_dps: 2.0, lighting: sun_left, duration_deg: 30, ir: true}
  box:
    type: box_filter
    inputs: {frames: camera/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  ir:
    type: ir_to_color
    inputs: {frames: box/frames}
    # the target returns ~1500-4000 at 2 m (reflectivity x 20000 / z^2): 6000 is white
    params: {full_scale: 6000, gamma: 0.5}
  tracker:
    type: rgbd_odometry
    inputs: {frames: ir/frames}
    params: {method: Intensity}
  trajectory:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {path: trajectory.txt, gt_path: groundtruth.txt}
  eval:
    type: evaluator
    inputs: {poses: tracker/poses}
