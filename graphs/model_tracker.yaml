# Frame-to-model tracking (KinectFusion, thesis 2.3) on the thesis's reference scenario: the
# model_tracker aligns each frame to a raycast of its own TSDF model, fuses it, and emits the
# model's mesh, so one node is tracker and mapper.
#   rvdslam run graphs/model_tracker.yaml
#   rvdslam run graphs/model_tracker.yaml --set tracker.method=difodo  # our DIFODO against the model
#   rvdslam run graphs/model_tracker.yaml --set camera.duration_deg=30     # a short arc
name: model-tracker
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
    type: model_tracker
    inputs: {frames: box/frames}
    params: {method: icp, voxel_size: 0.005, block_resolution: 8, mesh_every_frames: 150}
  trajectory:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {path: trajectory.txt, gt_path: groundtruth.txt}
  mesh:
    type: mesh_writer
    inputs: {mesh: tracker/mesh}
    params: {path: mesh.ply}
  eval:
    type: evaluator
    inputs: {poses: tracker/poses, mesh: tracker/mesh}
    params: {gt_mesh: target.ply}
