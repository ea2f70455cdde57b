# The default pipeline split between the chaser's computer (camera, filter, tracker) and a ground
# station (mapper, writers, evaluator). On loopback as written; for real machines put their
# addresses here or pass --hosts FILE. Start both (either order):
#   rvdslam run graphs/split.yaml --machine ground
#   rvdslam run graphs/split.yaml --machine chaser
name: split
mode: lossless
machines:
  chaser: {listen: "tcp/127.0.0.1:7451", control: "tcp/127.0.0.1:7452"}
  ground: {listen: "tcp/127.0.0.1:7453", control: "tcp/127.0.0.1:7454"}
nodes:
  camera:
    type: scenario
    machine: chaser
    params: {spin_rate_dps: 2.0, duration_deg: 90}
  box:
    type: box_filter
    machine: chaser
    inputs: {frames: camera/frames}
    params: {v_max: 380}
  tracker:
    type: difodo
    machine: chaser
    inputs: {frames: box/frames}
    compress: {frames: png}     # lossless image compression on the down-link
  mapper:
    type: tsdf
    machine: ground
    inputs: {frames: tracker/frames}
  trajectory:
    type: trajectory_writer
    machine: ground
    inputs: {poses: tracker/poses}
    params: {gt_path: groundtruth.txt}
  mesh:
    type: mesh_writer
    machine: ground
    inputs: {mesh: mapper/mesh}
  eval:
    type: evaluator
    machine: ground
    inputs: {poses: tracker/poses, mesh: mapper/mesh}
