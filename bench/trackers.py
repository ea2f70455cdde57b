"""Trackers side by side: rate and accuracy of each on the same frames, in one run.

Per tracker - kiss_icp, rgbd_odometry (PointToPlane, Hybrid, Intensity; frame to frame, and
PointToPlane to key frames), ground_truth, and difodo when `nodes/trackers/difodo.py`
imports - the frames go through the node's `process` (what the runtime calls), timed per
frame; the figures are the rate (frames / total time, at the frames' own resolution), ATE
(RMSE after SE(3) alignment), RPE over one frame, and frames lost. Trackers take turns frame by
frame (who goes first rotates), so load from other processes hits all alike; ratios are vs
difodo when it runs.

    python bench/trackers.py [--data DIR] [--frames 50] [--box] [--only kiss_icp ...]

`--data` is any TUM RGB-D folder (default the real redkitchen-50, 640x480); a scenario
recording at 512x424 needs `--box` (the `box_filter` defaults, `v_max` 380 to drop the
floor), or the trackers follow the static lab instead of the tumbling target:
`--data recordings/scenario-arc --box --frames 0`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/trackers.py`
from bench.figures import REDKITCHEN, figure  # noqa: E402
from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.lib import metrics
from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.nodes.trackers.base import Tracker
from rvdslam.nodes.trackers.ground_truth import GroundTruth
from rvdslam.nodes.trackers.kiss_icp import KissIcp
from rvdslam.nodes.trackers.rgbd_odometry import RgbdOdometry


def trackers() -> dict[str, Callable[[], Tracker]]:
    makers: dict[str, Callable[[], Tracker]] = {}
    try:
        from rvdslam.nodes.trackers.difodo import Difodo

        makers["difodo"] = Difodo
    except Exception as exc:  # not there yet, or broken: the others still run
        print(f"# difodo skipped: {type(exc).__name__}: {exc}", flush=True)
    makers["kiss_icp"] = KissIcp
    for method in ("PointToPlane", "Hybrid", "Intensity"):
        makers[f"rgbd_{method.lower()}"] = lambda m=method: RgbdOdometry(
            method=m, reference="frame"
        )
    makers["rgbd_pointtoplane_keyframe"] = RgbdOdometry  # its defaults
    makers["ground_truth"] = GroundTruth
    return makers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REDKITCHEN, help="a TUM RGB-D folder")
    ap.add_argument("--frames", type=int, default=50, help="frames to track (0: all)")
    ap.add_argument("--box", action="store_true", help="box-filter the frames (scenario)")
    ap.add_argument("--only", nargs="*", help="tracker names to run (default: all)")
    args = ap.parse_args()

    reader = TumReader(path=str(args.data), stop=args.frames or None)
    frames: list[RGBDFrame] = [emitted["frames"] for emitted in reader.generate()]
    if args.box:
        from rvdslam.nodes.filters.box_filter import BoxFilter

        box = BoxFilter(v_max=380)
        frames = [box.process("frames", f)["frames"] for f in frames]
    if not frames or any(f.gt_pose is None for f in frames):
        sys.exit(f"{args.data}: every frame needs ground truth (groundtruth.txt) for ATE")
    f0 = frames[0]
    boxed = ", box-filtered" if args.box else ""
    print(f"# {args.data.name}: {len(frames)} frames at {f0.width}x{f0.height}{boxed}", flush=True)

    makers = trackers()
    if args.only:
        unknown = set(args.only) - set(makers)
        if unknown:
            sys.exit(f"unknown trackers {sorted(unknown)}; choose from {sorted(makers)}")
        makers = {k: v for k, v in makers.items() if k in args.only}
    nodes = {name: make() for name, make in makers.items()}
    names = list(nodes)
    poses: dict[str, list[Pose]] = {n: [] for n in names}
    seconds = dict.fromkeys(names, 0.0)
    for i, frame in enumerate(frames):
        for k in range(len(names)):
            name = names[(i + k) % len(names)]
            t0 = time.perf_counter()
            out = nodes[name].process("frames", frame)
            seconds[name] += time.perf_counter() - t0
            poses[name].append(out["poses"])

    ref = np.array([f.gt_pose for f in frames])
    res = f"{f0.width}x{f0.height}"
    hz = {n: len(frames) / seconds[n] for n in names}
    ate = {}
    for n in names:
        est = np.array([p.T for p in poses[n]])
        ate[n] = metrics.ate(ref, est).trans_m.rmse
        rpe = metrics.rpe(ref, est, delta=1)
        peer = "difodo" if "difodo" in names and n not in ("difodo", "ground_truth") else None
        figure(
            f"trackers.{n}.rate_{res}",
            hz[n],
            "Hz",
            *((hz[n] / hz[peer], peer) if peer else ()),
        )
        figure(
            f"trackers.{n}.ate",
            ate[n] * 1000,
            "mm",
            *((ate[peer] / ate[n], peer) if peer and ate[n] > 0 else ()),
        )
        figure(f"trackers.{n}.rpe_trans", rpe.trans_m.rmse * 1000, "mm")
        figure(f"trackers.{n}.rpe_rot", rpe.rot_deg.rmse, "deg")
        figure(f"trackers.{n}.lost", sum(not p.tracking_ok for p in poses[n]), "frames")


if __name__ == "__main__":
    main()
