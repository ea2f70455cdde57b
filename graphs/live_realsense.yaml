# A live Intel RealSense (D4xx) pointed at a target: depth aligned to colour, DIFODO tracking,
# the pose graph for drift (key frames, loop closure), a key-frame TSDF model and the viewer,
# in realtime mode (each stage takes the newest frame; drops are counted per link).
#   rvdslam devices                                                     # which cameras are here
#   rvdslam run graphs/live_realsense.yaml
#   rvdslam run graphs/live_realsense.yaml --set camera.serial=123456789 --set viewer.mode=spawn
#   rvdslam run graphs/live_realsense.yaml --set camera.path=take.db3 --mode lossless  # a recording
#   rvdslam record graphs/live_realsense.yaml --only                    # a TUM recording
# Intrinsics and distortion are the camera's own; `rvdslam calibrate` can replace them.
name: live_realsense
mode: realtime
nodes:
  camera:
    type: realsense
    params: {width: 640, height: 480, fps: 30, align: depth_to_color, visual_preset: high_accuracy}
  range:
    type: depth_range
    inputs: {frames: camera/frames}
    params: {z_min: 0.3, z_max: 3.0}  # the target's working range; the lab behind is cut
  tracker:
    type: difodo
    inputs: {frames: range/frames}
  graph:
    type: pose_graph
    inputs: {frames: tracker/frames}
    params: {keyframe_deg: 5.0, loop_angle_deg: 25.0}
  mapper:
    type: keyframe_tsdf
    # lossless links even in realtime: a lost correction would leave the mesh inconsistent
    inputs:
      keyframes: {from: graph/keyframes, mode: lossless}
      poses: {from: graph/keyframe_poses, mode: lossless}
    params: {voxel_size: 0.005, weight_threshold: 2.0}
  trajectory:
    type: trajectory_writer
    inputs: {poses: {from: graph/trajectory, mode: lossless}}
    params: {path: trajectory.txt}
  odometry:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {path: odometry.txt}
  mesh:
    type: mesh_writer
    inputs: {mesh: mapper/mesh}
    params: {path: mesh.ply}
  viewer:
    type: rerun_viewer
    inputs: {frames: range/frames, poses: tracker/poses, mesh: mapper/mesh, status: "@telemetry"}
    params: {mode: save, path: viewer.rrd, max_image_hz: 5, jpeg_quality: 80}
