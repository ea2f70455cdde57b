"""Frame-to-model tracking: model_tracker (icp, difodo, odometry) vs Open3D's dense SLAM.

On the same frames in one run, each tracker's ATE, RPE (1 frame), end drift and rate:

- `model_tracker` with `method: icp` and `method: difodo` (ours, TsdfVolume underneath), with
  its defaults and, as `..._before`, with the settings before issue 18 (`downsample: 1`,
  `integrate_every: 1`: raycast, align and fuse every frame at full resolution);
- `model_tracker` with `method: odometry`: Open3D's dense SLAM's aligner on our model, depth
  (PointToPlane) or depth and colour (`_hybrid`, the model fused and ray cast in colour);
- Open3D's own `t.pipelines.slam.Model` loop, as its dense_slam example runs it
  (`track_frame_to_model` against the previous `synthesize_model_frame`, `update_frame_pose`,
  `integrate`), with the same voxel size, truncation, block resolution and depth range;
- the frame-to-frame trackers `difodo` and `rgbd_odometry` (PointToPlane).

Besides RPE over one frame, RPE over 1 s (every pair of frames 1 s apart): drift the ATE's
alignment hides. `--starts` reruns each tracker from later frames too (the trajectory from
there to the end) and prints each run's ATE and the geometric mean of the ratios against
Open3D's: on 50 frames one run's ATE moves by 0.1-0.4 mm with any setting, so one ratio
decides little (redkitchen-50: 1 % behind from frame 0, 11 % over starts 0, 3, 6, 10, 15).

Ratios are against Open3D's SLAM: `ATE x r` is Open3D's ATE / ours (> 1: ours more accurate),
`Hz x r` ours / Open3D's (> 1: ours faster). Rates: `rate` frames per CPU second of the process
(what another load on the machine cannot lower much), `rate_wall` per second. Sources: the shipped
60-frame arc (`recordings/scenario-arc`, box-filtered with v_max 380), redkitchen-50 (640x480, a
whole room), or `--source scenario`: the thesis's scenario rendered in memory (2 deg/s,
`--degrees` of spin, every `--stride`-th frame).

    .venv/bin/python bench/model_tracker.py [--source arc kitchen] [--voxel 0.005]
    .venv/bin/python bench/model_tracker.py --source scenario --degrees 90 --stride 3
    .venv/bin/python bench/model_tracker.py --source kitchen --starts 0 3 6 10 15
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import open3d.core as o3c

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/...`
from bench.figures import REDKITCHEN, REPO, figure  # noqa: E402
from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.filters.box_filter import BoxFilter
from rvdslam.nodes.lib import metrics, se3
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.difodo import Difodo
from rvdslam.nodes.trackers.model_tracker import ModelTracker
from rvdslam.nodes.trackers.rgbd_odometry import RgbdOdometry

ARC = REPO / "recordings" / "scenario-arc"


def load(source: str, degrees: float, stride: int) -> list[RGBDFrame]:
    if source == "kitchen":
        return [e["frames"] for e in TumReader(path=str(REDKITCHEN)).generate()]
    box = BoxFilter(v_max=380)
    if source == "arc":
        raw = [e["frames"] for e in TumReader(path=str(ARC)).generate()]
    else:
        from rvdslam.nodes.drivers.scenario import Scenario

        scenario = Scenario(spin_rate_dps=2.0, duration_deg=degrees)
        raw = [scenario.frame(i) for i in range(0, scenario.n_frames, stride)]
    return [box.process("frames", f)["frames"] for f in raw]


def open3d_slam(frames: list[RGBDFrame], a: argparse.Namespace) -> list[np.ndarray]:
    """Open3D's dense SLAM loop (examples/python/t_reconstruction_system/dense_slam.py)."""
    f = frames[0]
    device = o3c.Device("CPU:0")
    K = o3c.Tensor(f.K)
    T = o3c.Tensor(np.eye(4))
    model = o3d.t.pipelines.slam.Model(a.voxel, a.block_resolution, 20000, T, device)
    frame = o3d.t.pipelines.slam.Frame(f.height, f.width, K, device)
    raycast = o3d.t.pipelines.slam.Frame(f.height, f.width, K, device)
    poses = []
    for i, f in enumerate(frames):
        frame.set_data_from_image("depth", o3d.t.geometry.Image(np.ascontiguousarray(f.depth)))
        frame.set_data_from_image("color", o3d.t.geometry.Image(np.ascontiguousarray(f.color)))
        if i > 0:
            try:
                result = model.track_frame_to_model(
                    frame, raycast, f.depth_scale, a.depth_max, a.depth_diff
                )
                T = T @ result.transformation
            except RuntimeError:  # degenerate: keep the pose (as a lost frame)
                pass
        poses.append(T.numpy())
        model.update_frame_pose(i, T)
        model.integrate(frame, f.depth_scale, a.depth_max, a.trunc)
        model.synthesize_model_frame(raycast, f.depth_scale, 0.1, a.depth_max, a.trunc, False)
    return poses


# frames, options -> each frame's pose, and CPU per frame of each phase the tracker times [ms]
Runner = Callable[[list[RGBDFrame], argparse.Namespace], tuple[list[np.ndarray], dict[str, float]]]


def node_runner(make: Callable[[], Any]) -> Runner:
    def run(frames: list[RGBDFrame], a: argparse.Namespace) -> tuple[list[np.ndarray], dict]:
        tracker = make()
        poses = []
        for f in frames:
            out = tracker.process("frames", f)
            pose = dict(out)["poses"]
            poses.append(pose.T)
        summary = tracker.summary()
        phases = {
            k.removesuffix("_ms_mean"): v for k, v in summary.items() if k.endswith("_ms_mean")
        }
        return poses, phases

    return run


def trackers(a: argparse.Namespace) -> dict[str, Runner]:
    volume = {
        "voxel_size": a.voxel,
        "block_resolution": a.block_resolution,
        "trunc_voxel_multiplier": a.trunc,
        "depth_max": a.depth_max,
        "color": False,
    }
    before = {"downsample": 1, "integrate_every": 1, **volume}
    colour = {**volume, "color": True}  # Hybrid aligns the model's ray-cast colour

    def old(method: str) -> ModelTracker:
        """The tracker as it was before issue 18: every pixel and frame, Open3D's ray cast."""
        tracker = ModelTracker(method=method, **before)
        tracker.volume.numba_kernels = False
        return tracker

    return {
        "open3d_slam": lambda frames, a: (open3d_slam(frames, a), {}),
        "model_tracker_icp_before": node_runner(lambda: old("icp")),
        "model_tracker_icp": node_runner(lambda: ModelTracker(method="icp", **volume)),
        "model_tracker_difodo_before": node_runner(lambda: old("difodo")),
        "model_tracker_difodo": node_runner(lambda: ModelTracker(method="difodo", **volume)),
        "model_tracker_odometry": node_runner(lambda: ModelTracker(method="odometry", **volume)),
        "model_tracker_odometry_hybrid": node_runner(
            lambda: ModelTracker(method="odometry", odometry_method="Hybrid", **colour)
        ),
        "difodo": node_runner(lambda: Difodo()),
        "rgbd_odometry": node_runner(lambda: RgbdOdometry(method="PointToPlane")),
    }


def start_ate(run: Runner, frames: list[RGBDFrame], a: argparse.Namespace) -> float:
    """ATE [m] of a fresh run of `run` on `frames`, against their ground truth."""
    ref = np.array([se3.inv(frames[0].gt_pose) @ f.gt_pose for f in frames])
    return metrics.ate(ref, np.array(run(frames, a)[0])).trans_m.rmse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--source", nargs="+", default=["arc", "kitchen"], choices=["arc", "kitchen", "scenario"]
    )
    parser.add_argument("--degrees", type=float, default=90.0, help="scenario: spin [deg]")
    parser.add_argument("--stride", type=int, default=1, help="scenario: every n-th frame")
    parser.add_argument("--voxel", type=float, default=0.005, help="voxel size [m]")
    parser.add_argument("--block-resolution", type=int, default=8)
    parser.add_argument("--trunc", type=float, default=4.0, help="truncation [voxels]")
    parser.add_argument("--depth-max", type=float, default=3.0, help="[m]")
    parser.add_argument("--depth-diff", type=float, default=0.07, help="Open3D SLAM outlier [m]")
    parser.add_argument("--only", nargs="*", help="run only these trackers")
    parser.add_argument(
        "--starts",
        nargs="*",
        type=int,
        default=[0],
        help="also run from these frames to the end (ATE each, mean ratio)",
    )
    a = parser.parse_args()  # fmt: skip
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    for source in a.source:
        frames = load(source, a.degrees, a.stride)
        ref = np.array([se3.inv(frames[0].gt_pose) @ f.gt_pose for f in frames])
        h, w = frames[0].depth.shape
        print(f"# {source}: {len(frames)} frames {w}x{h}, voxel {a.voxel * 1000:g} mm", flush=True)
        peer: dict[str, float] = {}
        peer_starts: dict[int, float] = {}
        for name, run in trackers(a).items():
            if a.only and name not in a.only:
                continue
            run(frames[:2], a)  # warm-up (numba kernels, Open3D allocations)
            t0, c0 = time.perf_counter(), time.process_time()
            poses, phases = run(frames, a)
            est = np.array(poses)
            hz = len(frames) / (time.process_time() - c0)
            hz_wall = len(frames) / (time.perf_counter() - t0)
            ate = metrics.ate(ref, est).trans_m.rmse
            rpe = metrics.rpe(ref, est, delta=1)
            stamps = np.array([f.stamp for f in frames])
            second = metrics.rpe(ref, est, 1.0, "seconds", stamps, all_pairs=True)
            drift = metrics.end_drift(ref, est).trans_m
            if name == "open3d_slam":
                peer = {
                    "ate": ate,
                    "hz": hz,
                    "drift": drift,
                    "rpe_1s_trans": second.trans_m.rmse,
                    "rpe_1s_rot": second.rot_deg.rmse,
                }
            vs = "open3d_slam" if peer and name != "open3d_slam" else None
            tag = f"{source}.{name}"
            figure(f"{tag}.ate", ate * 1000, "mm", peer["ate"] / ate if vs else None, vs)
            figure(f"{tag}.rpe_trans", rpe.trans_m.rmse * 1000, "mm")
            figure(f"{tag}.rpe_rot", rpe.rot_deg.rmse, "deg")
            for key, value, unit, scale in (
                ("rpe_1s_trans", second.trans_m.rmse, "mm", 1000),
                ("rpe_1s_rot", second.rot_deg.rmse, "deg", 1),
            ):
                ratio = peer[key] / value if vs and value > 0 else None
                figure(f"{tag}.{key}", value * scale, unit, ratio, vs)
            figure(
                f"{tag}.end_drift", drift * 1000, "mm", peer["drift"] / drift if vs else None, vs
            )
            goal = "15 Hz" if name.startswith("model_tracker") else None
            figure(f"{tag}.rate", hz, "Hz", hz / peer["hz"] if vs else None, vs, goal)
            figure(f"{tag}.rate_wall", hz_wall, "Hz")
            for phase, ms in phases.items():  # CPU of the tracking thread per frame
                figure(f"{tag}.{phase}_cpu", ms, "ms")
            later = [s for s in a.starts if 0 < s < len(frames) - 2]
            if later:
                ates = {0: ate, **{s: start_ate(run, frames[s:], a) for s in later}}
                if name == "open3d_slam":
                    peer_starts = ates
                for s, x in ates.items():
                    r = peer_starts[s] / x if vs and s in peer_starts else None
                    figure(f"{tag}.ate_from_{s}", x * 1000, "mm", r, vs)
                if vs and peer_starts:
                    logs = [np.log(peer_starts[s] / x) for s, x in ates.items() if s in peer_starts]
                    figure(f"{tag}.ate_starts_ratio", float(np.exp(np.mean(logs))), "", None)
        print(f"# load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)


if __name__ == "__main__":
    main()
