"""DIFODO's settings per resolution: downsample x pyramid levels x occlusion test, on TUM folders.

The study behind `difodo`'s defaults (nodes/trackers/difodo.py: AUTO_SETTINGS, occlusion_slope): per
folder and per setting, the frames go through the node's `process` (what the runtime calls);
printed are the ATE (RMSE after SE(3) alignment), the frame-to-frame RPE, the frames lost and
the rate (CPU time of this thread, so other processes' load counts less). Settings take turns
frame by frame, so load from other processes hits all alike.

    python bench/difodo_defaults.py [--data DIR ...] [--boxed DIR ...] [--frames 0]

`--boxed` folders are box-filtered first (the `box_filter` defaults with `v_max` 380, as
graphs/default.yaml does for the scenario, whose trackers would otherwise follow the lab).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/...`
from rvdslam.nodes.drivers.tum_reader import TumReader
from rvdslam.nodes.lib import metrics
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.difodo import Difodo

GRID = {"downsample": (1, 2), "ctf_levels": (3, 4, 5), "occlusion_slope": (0.0, 4.0, 8.0)}


def load(folder: Path, frames: int, box: bool) -> list[RGBDFrame]:
    """Depth frames of a TUM folder with ground truth, box-filtered if asked."""
    reader = TumReader(path=str(folder), color=False, stop=frames or None)
    out = [e["frames"] for e in reader.generate()]
    if box:
        from rvdslam.nodes.filters.box_filter import BoxFilter

        f = BoxFilter(v_max=380)
        out = [f.process("frames", frame)["frames"] for frame in out]
    if not out or any(frame.gt_pose is None for frame in out):
        sys.exit(f"{folder}: every frame needs ground truth (groundtruth.txt)")
    return out


def study(frames: list[RGBDFrame], grid: dict[str, tuple]) -> list[dict[str, float]]:
    """One row per grid point: settings, ATE, RPE, end drift, lost frames, CPU rate."""
    settings = [
        dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())
    ]
    trackers = [Difodo(**s) for s in settings]
    poses: list[list[np.ndarray]] = [[] for _ in settings]
    cpu = [0.0] * len(settings)
    trackers[0].process("frames", frames[0])  # load or compile the kernels outside the timing
    trackers[0].reset()
    for k, frame in enumerate(frames):
        for j in np.roll(np.arange(len(settings)), k):  # who goes first rotates
            c0 = time.thread_time()
            poses[j].append(trackers[j].process("frames", frame)["poses"].T)
            cpu[j] += time.thread_time() - c0
    gt = np.array([f.gt_pose for f in frames])
    rows = []
    for s, tracker, est, seconds in zip(settings, trackers, poses, cpu, strict=True):
        est_a = np.array(est)
        rel = [np.linalg.inv(gt[i]) @ gt[i + 1] for i in range(len(gt) - 1)]
        err = [np.linalg.inv(r) @ np.linalg.inv(est_a[i]) @ est_a[i + 1] for i, r in enumerate(rel)]
        rpe = float(np.sqrt(np.mean([np.sum(e[:3, 3] ** 2) for e in err])))
        ate = metrics.ate(gt, est_a).trans_m.rmse
        end = np.linalg.inv(np.linalg.inv(gt[0]) @ gt[-1]) @ np.linalg.inv(est_a[0]) @ est_a[-1]
        drift = np.degrees(np.arccos(np.clip((np.trace(end[:3, :3]) - 1) / 2, -1, 1)))
        rows.append(
            {
                **s,
                "ate_mm": ate * 1e3,
                "rpe_mm": rpe * 1e3,
                "drift_deg": drift,
                "lost": tracker.frames_lost,
                "cpu_hz": len(frames) / seconds,
            }
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, action="append", default=[], help="a TUM folder")
    ap.add_argument("--boxed", type=Path, action="append", default=[], help="... box-filtered")
    ap.add_argument("--frames", type=int, default=0, help="frames per folder (0: all)")
    for name, values in GRID.items():
        ap.add_argument(f"--{name}", type=float, nargs="+", default=values, help="grid values")
    args = ap.parse_args()
    if not args.data and not args.boxed:
        ap.error("give at least one --data or --boxed folder")
    for folder, box in [(d, False) for d in args.data] + [(d, True) for d in args.boxed]:
        frames = load(folder, args.frames, box)
        f0 = frames[0]
        print(f"# {folder.name}: {len(frames)} frames at {f0.width}x{f0.height}", flush=True)
        print("downsample levels occlusion  ATE[mm] RPE[mm] drift[deg] lost  CPU[Hz]")
        grid = {name: tuple(getattr(args, name)) for name in GRID}
        grid = {
            k: tuple(int(x) for x in v) if k != "occlusion_slope" else v for k, v in grid.items()
        }
        for r in study(frames, grid):
            print(
                f"{r['downsample']:10d} {r['ctf_levels']:6d} {r['occlusion_slope']:9.1f}"
                f" {r['ate_mm']:8.2f} {r['rpe_mm']:7.2f} {r['drift_deg']:10.2f} {r['lost']:4d}"
                f" {r['cpu_hz']:8.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
