# Replay a recording in the TUM layout through the default pipeline: the shipped scenario arc by
# default; any other with --set camera.path=DIR (and --set eval.gt_mesh= when it has no mesh).
#   rvdslam run graphs/replay.yaml
#   rvdslam run graphs/replay.yaml --set camera.mode=virtual_camera --mode realtime   # live rate
name: replay
mode: lossless
nodes:
  camera:
    type: tum_reader
    params: {path: recordings/scenario-arc, mode: file_reader}
  box:
    type: box_filter
    inputs: {frames: camera/frames}
    params: {u_min: 40, u_max: 450, v_min: 100, v_max: 380, z_max: 2.3}
  tracker:
    type: difodo
    inputs: {frames: box/frames}
  mapper:
    type: tsdf
    inputs: {frames: tracker/frames}
    params: {voxel_size: 0.005}
  trajectory:
    type: trajectory_writer
    inputs: {poses: tracker/poses}
    params: {gt_path: groundtruth.txt}
  mesh:
    type: mesh_writer
    inputs: {mesh: mapper/mesh}
  eval:
    type: evaluator
    inputs: {poses: tracker/poses, mesh: mapper/mesh}
    params: {gt_mesh: recordings/scenario-arc/target.ply}
