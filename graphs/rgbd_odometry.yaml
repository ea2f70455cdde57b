# The default scenario graph tracked by rgbd_odometry (same as `rvdslam run graphs/default.yaml
# --set tracker.type=rgbd_odometry`).
name: rgbd_odometry
mode: lossless
nodes:
  camera:
    type: scenario
    params: {spin_rate_dps: 2.0, lighting: lab, duration_deg: 360, target_path: target.ply}
  box:
    type: box_filter
    inputs: {frames: camera/frames}
    # the thesis's bounds (table 6-7); v_max 380 instead of 424 also cuts this scene's lab floor
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  tracker:
    type: rgbd_odometry
    inputs: {frames: box/frames}
  mapper:
    type: tsdf
    inputs: {frames: tracker/frames}
    params: {voxel_size: 0.005}
  trajectory:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {path: trajectory.txt, gt_path: groundtruth.txt}
  mesh:
    type: mesh_writer
    inputs: {mesh: mapper/mesh}
    params: {path: mesh.ply}
  eval:
    type: evaluator
    inputs: {poses: tracker/poses, mesh: mapper/mesh}
    params: {gt_mesh: target.ply}
