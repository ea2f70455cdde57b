"""Our DIFODO against MRPT's CDifodo (Debian libmrpt-vision-dev) on the same depth frames.

Builds the small C++ harness in bench/difodo_reference/ into bench/build/ (CMake), runs it
and our `difodo` node alternately on the same TUM folder at the same resolution and
pyramid levels, and prints per implementation the frame rate (best of --rounds, wall clock
and per CPU second of the tracking thread, PNG decoding excluded) and the ATE against
ground truth, plus the ratios (ours vs MRPT; >= 1 means ours is at least as fast / as
accurate).

    .venv/bin/python bench/difodo_reference.py [--data DIR] [--downsample 1] [--levels 4]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rvdslam.nodes.lib import se3, tum
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.difodo import Difodo

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "bench" / "difodo_reference"
BUILD = ROOT / "bench" / "build" / "difodo_reference"


def build_harness() -> Path:
    """Configure and build the MRPT harness (incremental); the executable's path."""
    if not (BUILD / "CMakeCache.txt").exists():
        subprocess.run(
            ["cmake", "-S", SOURCE, "-B", BUILD, "-DCMAKE_BUILD_TYPE=Release"],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    subprocess.run(["cmake", "--build", BUILD], check=True, stdout=subprocess.DEVNULL)
    return BUILD / "difodo_reference"


def load_frames(folder: Path) -> list[RGBDFrame]:
    """Every depth frame of a TUM folder, in memory."""
    from rvdslam.nodes.drivers.tum_reader import TumReader

    return [e["frames"] for e in TumReader(path=str(folder), color=False).generate()]


def run_ours(frames: list[RGBDFrame], args: argparse.Namespace) -> tuple[float, float, np.ndarray]:
    """(wall Hz, CPU Hz, poses) of one pass; the first frame (no motion) is not timed."""
    tracker = Difodo(downsample=args.downsample, ctf_levels=args.levels, max_depth=args.max_depth)
    poses = [tracker.process("frames", frames[0])["poses"].T]
    wall = cpu = 0.0
    for frame in frames[1:]:
        t0, c0 = time.perf_counter(), time.thread_time()
        out = tracker.process("frames", frame)
        cpu += time.thread_time() - c0
        wall += time.perf_counter() - t0
        poses.append(out["poses"].T)
    n = len(frames) - 1
    return n / wall, n / cpu, np.array(poses)


def run_mrpt(exe: Path, args: argparse.Namespace) -> tuple[float, float, np.ndarray]:
    """(wall Hz, CPU Hz, poses) of one pass of MRPT's CDifodo."""
    out_path = BUILD / "mrpt_trajectory.txt"
    cmd = [exe, args.data, out_path, args.downsample, args.levels, args.max_depth, 1]
    text = subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True)
    figures = dict(line.split() for line in text.stdout.splitlines() if line.strip())
    _, poses = tum.read_trajectory(out_path)
    return float(figures["hz"]), float(figures["cpu_hz"]), poses


def ate(est: np.ndarray, gt: np.ndarray) -> float:
    """RMS position error [m] after the best rigid alignment (Umeyama, no scale)."""
    a, b = est[:, :3, 3], gt[:, :3, 3]
    mu_a, mu_b = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((b - mu_b).T @ (a - mu_a))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return float(np.sqrt(np.mean(np.sum((b - (a - mu_a) @ R.T - mu_b) ** 2, axis=1))))


def rpe(est: np.ndarray, gt: np.ndarray) -> float:
    """RMS translational error of frame-to-frame motion [m]."""
    errs = [
        se3.inv(se3.inv(gt[k]) @ gt[k + 1]) @ se3.inv(est[k]) @ est[k + 1]
        for k in range(len(est) - 1)
    ]
    return float(np.sqrt(np.mean([np.sum(e[:3, 3] ** 2) for e in errs])))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/redkitchen-50")
    parser.add_argument("--downsample", type=int, default=1, help="pixel step (1: 640x480)")
    parser.add_argument("--levels", type=int, default=4, help="coarse-to-fine levels")
    parser.add_argument("--max-depth", type=float, default=5.0, help="[m]")
    parser.add_argument("--rounds", type=int, default=3, help="alternating timed passes each")
    args = parser.parse_args()

    exe = build_harness()
    frames = load_frames(args.data)
    gt_t, gt_all = tum.read_trajectory(args.data / "groundtruth.txt")
    gt = gt_all[[int(np.argmin(np.abs(gt_t - f.stamp))) for f in frames]]
    run_ours(frames[:3], args)  # compile / load the numba kernels outside the timing

    ours, mrpt = [], []
    for _ in range(args.rounds):
        mrpt.append(run_mrpt(exe, args))
        ours.append(run_ours(frames, args))
    hz, cpu_hz = max(r[0] for r in ours), max(r[1] for r in ours)
    m_hz, m_cpu_hz = max(r[0] for r in mrpt), max(r[1] for r in mrpt)
    poses, m_poses = ours[-1][2], mrpt[-1][2]
    err, m_err = ate(poses, gt), ate(m_poses, gt)
    rel, m_rel = rpe(poses, gt), rpe(m_poses, gt)

    h, w = frames[0].height // args.downsample, frames[0].width // args.downsample
    print(f"resolution {w}x{h} px, levels {args.levels}, frames {len(frames)}")
    print(f"difodo_hz {hz:.1f} Hz {hz / m_hz:.2f}x vs mrpt")
    print(f"mrpt_difodo_hz {m_hz:.1f} Hz")
    print(f"difodo_cpu_hz {cpu_hz:.1f} Hz {cpu_hz / m_cpu_hz:.2f}x vs mrpt")
    print(f"mrpt_difodo_cpu_hz {m_cpu_hz:.1f} Hz")
    print(f"difodo_ate {err * 1000:.2f} mm {m_err / err:.2f}x vs mrpt")
    print(f"mrpt_difodo_ate {m_err * 1000:.2f} mm")
    print(f"difodo_rpe {rel * 1000:.2f} mm {m_rel / rel:.2f}x vs mrpt")
    print(f"mrpt_difodo_rpe {m_rel * 1000:.2f} mm")
    print(f"speed_ratio {hz / m_hz:.2f} x")
    print(f"ate_ratio {m_err / err:.2f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
