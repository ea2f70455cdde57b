"""The built-in nodes by short name (the `rvdslam.catalogs` entry point points here).

Loading the catalog also registers the domain's message types, so the codec can decode them
in a process that has not imported any node yet.
"""

import rvdslam.nodes.lib.messages  # noqa: F401  (registers the message types)

NODES: dict[str, str] = {
    "evaluator": "rvdslam.nodes.sinks.evaluator:Evaluator",
    "rerun_viewer": "rvdslam.nodes.sinks.rerun_viewer:RerunViewer",
    "scenario": "rvdslam.nodes.drivers.scenario:Scenario",
    "tum_reader": "rvdslam.nodes.drivers.tum_reader:TumReader",
    "realsense": "rvdslam.nodes.drivers.realsense:RealSense",
    "kinect2": "rvdslam.nodes.drivers.kinect2:Kinect2",
    "azure_kinect": "rvdslam.nodes.drivers.azure_kinect:AzureKinect",
    "recorder": "rvdslam.nodes.sinks.recorder:Recorder",
    "tsdf": "rvdslam.nodes.mappers.tsdf:Tsdf",
    "keyframe_tsdf": "rvdslam.nodes.mappers.keyframe_tsdf:KeyframeTsdf",
    "kiss_icp": "rvdslam.nodes.trackers.kiss_icp:KissIcp",
    "difodo": "rvdslam.nodes.trackers.difodo:Difodo",
    "rgbd_odometry": "rvdslam.nodes.trackers.rgbd_odometry:RgbdOdometry",
    "ground_truth": "rvdslam.nodes.trackers.ground_truth:GroundTruth",
    "model_tracker": "rvdslam.nodes.trackers.model_tracker:ModelTracker",
    "pose_graph": "rvdslam.nodes.trackers.pose_graph:PoseGraph",
    "trajectory_writer": "rvdslam.nodes.sinks.trajectory_writer:TrajectoryWriter",
    "box_filter": "rvdslam.nodes.filters.box_filter:BoxFilter",
    "depth_range": "rvdslam.nodes.filters.depth_range:DepthRange",
    "undistort": "rvdslam.nodes.filters.undistort:Undistort",
    "ir_to_color": "rvdslam.nodes.filters.ir_to_color:IrToColor",
    "stereo_depth": "rvdslam.nodes.filters.stereo_depth:StereoDepth",
    "mesh_writer": "rvdslam.nodes.sinks.mesh_writer:MeshWriter",
    "pointcloud_writer": "rvdslam.nodes.sinks.pointcloud_writer:PointCloudWriter",
    "report": "rvdslam.nodes.sinks.report:Report",
}
