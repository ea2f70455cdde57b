# Frame-to-model tracking on a recording: the shipped scenario arc (60 frames, 32 deg of spin),
# box-filtered, tracked against the model_tracker's own TSDF model, whose mesh it also emits.
#   rvdslam run graphs/model_tracker_replay.yaml
#   rvdslam run graphs/model_tracker_replay.yaml --set tracker.method=difodo
#   rvdslam run graphs/model_tracker_replay.yaml --set reader.path=/data/other-recording
name: model-tracker-replay
mode: lossless
nodes:
  reader:
    type: tum_reader
    params: {path: recordings/scenario-arc}
  box:
    type: box_filter
    inputs: {frames: reader/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  tracker:
    type: model_tracker
    inputs: {frames: box/frames}
    params: {method: icp, voxel_size: 0.005, block_resolution: 8, mesh_every_frames: 30}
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
