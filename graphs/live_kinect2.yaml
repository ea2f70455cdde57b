# A live Kinect v2 (libfreenect2, README 'Live sensors') pointed at a target, as the thesis ran
# it: colour registered onto the 512x424 depth image, the thesis's box filter, DIFODO tracking,
# the pose graph for drift (key frames, loop closure), a key-frame TSDF model and the viewer,
# in realtime mode (each stage takes the newest frame; drops are counted per link).
#   rvdslam devices --kind kinect2                                      # is it there?
#   rvdslam run graphs/live_kinect2.yaml
#   rvdslam run graphs/live_kinect2.yaml --set camera.rate_hz=15 --set viewer.mode=spawn
#   rvdslam record graphs/live_kinect2.yaml --only                      # a TUM recording
# Intrinsics are the device's own IR-camera parameters (depth is undistorted by libfreenect2).
name: live_kinect2
mode: realtime
nodes:
  camera:
    type: kinect2
    params: {rate_hz: 30, color: true, ir: true, pipeline: cpu}
  range:
    type: box_filter
    inputs: {frames: camera/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 424, z_max: 2.3}  # thesis, table 6-7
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
