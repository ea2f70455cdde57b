"""Sweep executors: wall time of one 8-point grid (the same short-arc point with 8 noise seeds)
run one at a time (`--jobs 1`), two at a time (`--jobs 2`) and on a 2-worker Dask LocalCluster
(`--cluster`), each through the real `rvdslam sweep` command, all in one run on the same data.

The Dask path's cost per point is its wall time above `--jobs 2` (the same two slots), times
two slots, over the points: task submission, the run folder packed on the worker and
unpacked here, the client's connection. The cluster's own start is excluded (a cluster
outlives one sweep).

    python -m bench.sweep [--points 8] [--frames 30]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.figures import REPO, figure

GRAPH = REPO / "bench" / "sweep_arc.yaml"


def sweep(out: Path, points: int, frames: int, *extra: str) -> float:
    """Wall time of one `rvdslam sweep` of `points` seeds into `out`; every point must complete."""
    seeds = ",".join(str(i) for i in range(points))
    cmd = [sys.executable, "-m", "rvdslam", "sweep", str(GRAPH), "--grid", f"camera.seed={seeds}"]
    cmd += ["--set", f"camera.frames={frames}", "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"sweep {' '.join(extra)} failed ({res.returncode}): {res.stderr[-2000:]}")
    return wall


def mean_point_s(out: Path) -> float:
    walls = [json.loads(p.read_text())["wall_s"] for p in (out / "points").glob("*/point.json")]
    return sum(walls) / len(walls)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--frames", type=int, default=30, help="frames per point (30)")
    args = ap.parse_args()
    from rvdslam.runtime.sweep.executors import local_cluster

    os.environ.setdefault("RERUN_ANALYTICS", "0")
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        sweep(root / "warm", 1, args.frames)  # numba's cache and the OS's file cache warm
        t1 = sweep(root / "j1", args.points, args.frames, "--jobs", "1")
        t2 = sweep(root / "j2", args.points, args.frames, "--jobs", "2")
        cluster = local_cluster(2)
        try:
            td = sweep(
                root / "dask", args.points, args.frames, "--cluster", cluster.scheduler_address
            )
        finally:
            cluster.close()
        n = args.points
        for mode in ("j1", "j2", "dask"):  # a point's own run, as its runner timed it
            figure(f"sweep.point_run_s ({mode}, mean)", mean_point_s(root / mode), "s")
        figure(f"sweep.wall_s ({n} points, jobs 1)", t1, "s")
        figure(f"sweep.wall_s ({n} points, jobs 2)", t2, "s", t1 / t2, "jobs 1", "x1.6")
        figure(f"sweep.wall_s ({n} points, dask 2 workers)", td, "s", t1 / td, "jobs 1", "x1.6")
        figure("sweep.dask_overhead_per_point_s", (td - t2) * 2 / n, "s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
