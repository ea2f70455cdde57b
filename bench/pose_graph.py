"""Drift reduction: trackers with and without the pose graph on one revolution of the scenario.

The thesis's reference scenario (2 deg/s, 15 Hz, box filter v_max 380, lossless), every
`--stride`-th frame of one full revolution (default 3: 900 of 2700 frames). Each frame is
rendered once and fed to every tracker; per tracker:

- without: the tracker's poses, and a `tsdf` mapper fusing every frame at them;
- with: the `pose_graph` after the tracker (its final corrected trajectory), and a
  `keyframe_tsdf` mapper fed its key frames and corrected key-frame poses.

Printed per tracker (one line per figure, `name value unit [ratio]`): ATE RMSE, end drift
(translation, rotation), mesh accuracy median / p95 and completeness (5 mm tolerance) without
and with, the ratio with/without, and the pose graph's own rate (mean, and its slowest frame:
a loop closure with optimisation) against the 15 Hz sensor rate.

    .venv/bin/python bench/pose_graph.py                       # full revolution, stride 3
    .venv/bin/python bench/pose_graph.py --stride 1            # all 2700 frames (slow)
    .venv/bin/python bench/pose_graph.py --frames 300 --trackers difodo
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import metrics
from rvdslam.nodes.lib.messages import PosedFrame
from rvdslam.nodes.mappers.keyframe_tsdf import KeyframeTsdf
from rvdslam.nodes.mappers.tsdf import Tsdf
from rvdslam.nodes.trackers.pose_graph import PoseGraph
from rvdslam.runtime.registry import resolve


class Lane:
    """One tracker with its two pipelines: plain mapper, and pose graph + key-frame mapper."""

    def __init__(self, name: str, voxel: float) -> None:
        self.name = name
        self.tracker = resolve(name)()
        self.mapper = Tsdf(voxel_size=voxel)
        self.graph = PoseGraph()
        self.kf_mapper = KeyframeTsdf(voxel_size=voxel, weight_threshold=2.0)
        self.gt: list[np.ndarray] = []
        self.odom: list[np.ndarray] = []
        self.graph_ms: list[float] = []
        self.lost = 0

    def feed(self, frame: Any) -> None:
        out = self.tracker.process("frames", frame)
        posed: PosedFrame = out["frames"]
        self.lost += not posed.tracking_ok
        self.gt.append(frame.gt_pose)
        self.odom.append(posed.pose)
        self.mapper.process("frames", posed)
        t0 = time.perf_counter()
        emitted = list(self.graph.process("frames", posed))
        self.graph_ms.append(1000 * (time.perf_counter() - t0))
        for port, msg in emitted:
            if port == "keyframes":
                self.kf_mapper.process("keyframes", msg)
            elif port == "keyframe_poses":
                self.kf_mapper.process("poses", msg)

    def report(self, target: tuple[np.ndarray, np.ndarray], stride: int) -> None:
        gt = np.array(self.gt)
        final = []
        for port, msg in self.graph.finish():  # the last frame may become a key frame here
            if port == "trajectory":
                final.append(msg.T)
            elif port == "keyframes":
                self.kf_mapper.process("keyframes", msg)
            elif port == "keyframe_poses":
                self.kf_mapper.process("poses", msg)
        final = np.array(final)
        mesh0 = [m for port, m in self.mapper.finish() if port == "mesh"][-1]
        mesh1 = [m for port, m in self.kf_mapper.finish() if port == "mesh"][-1]
        n = self.name
        rows: list[tuple[str, float, float, str]] = []
        for label, est, mesh in (("odom", np.array(self.odom), mesh0), ("graph", final, mesh1)):
            ate = metrics.ate(gt, est, "se3").trans_m.rmse
            drift = metrics.end_drift(gt, est)
            rec = metrics.reconstruction(mesh.vertices, mesh.triangles, *target)
            rows.append((label, ate, drift.trans_m, drift.rot_deg))
            print(f"{n}.{label}.ate_rmse {ate * 1e3:.2f} mm")
            print(f"{n}.{label}.end_drift_trans {drift.trans_m * 1e3:.2f} mm")
            print(f"{n}.{label}.end_drift_rot {drift.rot_deg:.3f} deg")
            print(f"{n}.{label}.mesh_accuracy_median {rec.accuracy_median_m * 1e3:.2f} mm")
            print(f"{n}.{label}.mesh_accuracy_p95 {rec.accuracy_p95_m * 1e3:.2f} mm")
            print(f"{n}.{label}.mesh_completeness {rec.completeness:.3f} fraction")
        (_, a0, t0, r0), (_, a1, t1, r1) = rows
        print(f"{n}.ate_ratio_graph_vs_odom {a1 / a0:.3f} ratio")
        print(f"{n}.drift_trans_ratio_graph_vs_odom {t1 / t0:.3f} ratio")
        print(f"{n}.drift_rot_ratio_graph_vs_odom {r1 / r0:.3f} ratio")
        print(f"{n}.frames_lost {self.lost} frames")
        ms = np.array(self.graph_ms)
        s = self.graph.summary()
        print(f"{n}.pose_graph.rate {1000 / ms.mean():.1f} Hz (stride {stride}; sensor 15 Hz)")
        print(f"{n}.pose_graph.frame_p95 {np.percentile(ms, 95):.1f} ms")
        print(f"{n}.pose_graph.frame_max {ms.max():.1f} ms")
        # at stride 1 key frames come `stride` times rarer per frame than here
        kf_ms = ms.sum() / max(1, s["keyframes"])
        print(f"{n}.pose_graph.per_keyframe {kf_ms:.1f} ms")
        for key in ("keyframes", "loop_checks", "loops_kept", "loops_rejected", "loops_pruned"):
            print(f"{n}.pose_graph.{key} {s[key]} count")
        print(f"{n}.pose_graph.optimise_mean {s['optimise_ms_mean'] or 0:.1f} ms")
        k = self.kf_mapper.summary()
        print(f"{n}.keyframe_tsdf.rebuilds {k['rebuilds']} count")
        print(f"{n}.keyframe_tsdf.rebuild_mean {k['rebuild_ms_mean'] or 0:.0f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stride", type=int, default=3, help="use every n-th frame")
    ap.add_argument("--frames", type=int, default=0, help="frames to use (0: one revolution)")
    ap.add_argument("--spin", type=float, default=2.0, help="spin rate [deg/s]")
    ap.add_argument("--trackers", default="difodo,kiss_icp", help="comma-separated")
    ap.add_argument("--voxel", type=float, default=0.005, help="TSDF voxel size [m]")
    args = ap.parse_args()
    revolution = round(360.0 / args.spin * 15.0)
    total = args.frames * args.stride if args.frames else revolution + 1  # back to the start
    scenario = Scenario(spin_rate_dps=args.spin, frames=total)
    box = BoxFilter(u_min=40, u_max=450, v_min=100, v_max=380, z_max=2.3)
    lanes = [Lane(name, args.voxel) for name in args.trackers.split(",")]
    indices = list(range(0, total, args.stride))
    if not args.frames and indices[-1] != revolution:
        indices.append(revolution)  # end exactly one revolution after the start
    t0 = time.perf_counter()
    for j, i in enumerate(indices):
        frame = box.process("frames", scenario.frame(i))["frames"]
        frame = dataclasses.replace(frame, seq=j)
        for lane in lanes:
            lane.feed(frame)
    print(f"frames {len(indices)} frames (stride {args.stride}, spin {args.spin} deg/s)")
    print(f"spin_covered {scenario.spin_deg(indices[-1]):.1f} deg")
    target = scenario.target_in_map()
    gt_mesh = (np.asarray(target.vertices), np.asarray(target.triangles))
    for lane in lanes:
        lane.report(gt_mesh, args.stride)
    print(f"wall_time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
