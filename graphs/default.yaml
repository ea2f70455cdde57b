# The main job: one full revolution of the thesis's reference scenario (a GEO satellite mock-up
# spinning at 2 deg/s, 2 m from a Kinect v2, 15 Hz), box-filtered, tracked frame to model, its
# drift taken out by the pose graph, fused into a key-frame TSDF model at 5 mm, and measured
# against ground truth. The best single pipeline over the whole target library and real frames
# (README, "The default graph"): the frame-to-model tracker (our DIFODO against the raycast
# model) with the pose graph after it.
#   rvdslam run graphs/default.yaml
#   rvdslam run graphs/default.yaml --set camera.target=upper_stage  # another library target
#   rvdslam run graphs/default.yaml --set tracker.type=kiss_icp      # another tracker
#   rvdslam run graphs/default.yaml --set camera.duration_deg=30     # a short arc
# trajectory.txt, metrics.json and report.png hold the pose graph's final trajectory (sent at
# the end of the stream); odometry.txt and metrics_odometry.json are the tracker's own.
name: default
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
    # room for the model from the start: a revolution fills 8,589 blocks of 8^3 voxels; the
    # default 20,000 held 117 MB of voxels from the first frame (it doubles when full)
    params: {voxel_size: 0.005, block_count: 10000}
  graph:
    type: pose_graph
    inputs: {frames: tracker/frames}
    params: {keyframe_deg: 5.0, loop_angle_deg: 25.0}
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
  # what to look at afterwards: report.png (trajectory, errors, rates, mesh by error) and
  # viewer.rrd (`rvdslam view RUN_DIR`); images once a second keep the recording small
  report:
    type: report
    inputs: {poses: {from: graph/trajectory, mode: lossless}, mesh: mapper/mesh, status: "@telemetry"}
    params: {gt_mesh: target.ply}
  viewer:
    type: rerun_viewer
    inputs: {frames: box/frames, poses: graph/poses, mesh: mapper/mesh, status: "@telemetry"}
    params: {mode: save, path: viewer.rrd, image_every: 15, jpeg_quality: 80}
