# Drift reduction (issue 8): KISS-ICP followed by the pose graph (key frames, loop closure when the
# spinning target shows a side again, Open3D pose-graph optimisation), and a key-frame TSDF that
# re-fuses the key frames at their corrected poses, so the mesh after a loop closure is one
# surface. One full revolution of the reference scenario (2 deg/s, 15 Hz).
#   rvdslam run graphs/pose_graph_kiss_icp.yaml
#   rvdslam run graphs/pose_graph_kiss_icp.yaml --set camera.duration_deg=30          # a short arc
#   rvdslam run graphs/pose_graph_kiss_icp.yaml --set tracker.type=difodo             # DIFODO instead
# trajectory.txt and the evaluator hold the final corrected trajectory (sent by the pose graph
# at the end of the stream); odometry.txt and metrics_odometry.json are the tracker's own, for
# comparison. In a realtime run (--mode realtime) the links from the pose graph stay lossless.
name: pose_graph_kiss_icp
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
    type: kiss_icp
    inputs: {frames: box/frames}
  graph:
    type: pose_graph
    inputs: {frames: tracker/frames}
    # frame refinement, off by default, helps KISS-ICP: one revolution at 10 deg/s, ATE with it
    # 7.8 / 8.2 mm on geo / box_wing, 13.5 / 13.5 mm without (bench/targets.py, --set)
    params: {keyframe_deg: 5.0, loop_angle_deg: 25.0, refine_frames: true}
  mapper:
    type: keyframe_tsdf
    # lossless links even in a realtime run: a lost correction would leave the mesh inconsistent
    inputs:
      keyframes: {from: graph/keyframes, mode: lossless}
      poses: {from: graph/keyframe_poses, mode: lossless}
    params: {voxel_size: 0.005, weight_threshold: 2.0}
  trajectory:
    type: trajectory_writer
    inputs: {poses: {from: graph/trajectory, mode: lossless}}  # sent in one burst at the end
    params: {path: trajectory.txt, gt_path: groundtruth.txt}
  odometry:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {path: odometry.txt}
  mesh:
    type: mesh_writer
    inputs: {mesh: mapper/mesh}
    params: {path: mesh.ply}
  eval:
    type: evaluator
    inputs: {poses: {from: graph/trajectory, mode: lossless}, mesh: mapper/mesh}
    params: {gt_mesh: target.ply}
  eval_odometry:  # the same figures without the pose graph (trajectory only)
    type: evaluator
    inputs: {poses: tracker/poses}
    params: {path: metrics_odometry.json}
