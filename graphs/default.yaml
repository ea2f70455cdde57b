# The main job: one full revolution of the thesis's reference scenario (a GEO satellite mock-up
# spinning at 2 deg/s, 2 m from a Kinect v2, 15 Hz), box-filtered, tracked by DIFODO, fused into
# a TSDF model at 5 mm, and measured against ground truth.
#   rvdslam run graphs/default.yaml
#   rvdslam run graphs/default.yaml --set tracker.type=kiss_icp      # another tracker
#   rvdslam run graphs/default.yaml --set camera.duration_deg=30     # a short arc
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
    type: difodo
    inputs: {frames: box/frames}
    params: {ctf_levels: 4}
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
  # what to look at afterwards: report.png (trajectory, errors, rates, mesh by error) and
  # viewer.rrd (`rvdslam view RUN_DIR`); images once a second keep the recording small
  report:
    type: report
    inputs: {poses: tracker/poses, mesh: mapper/mesh, status: "@telemetry"}
    params: {gt_mesh: target.ply}
  viewer:
    type: rerun_viewer
    inputs: {frames: box/frames, poses: tracker/poses, mesh: mapper/mesh, status: "@telemetry"}
    params: {mode: save, path: viewer.rrd, image_every: 15, jpeg_quality: 80}
