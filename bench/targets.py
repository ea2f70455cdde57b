"""Generalisation: every tracker with and without the pose graph on every library target and on
redkitchen-50 - ATE and end drift per tracker x drift reduction x target.

    .venv/bin/python bench/targets.py                       # the study: 1 revolution at 2 deg/s
    .venv/bin/python bench/targets.py --spin 10 --targets geo,upper_stage --trackers kiss_icp

It runs `graphs/sweep_targets.yaml` through `rvdslam sweep` (each point its own lossless run in
its own process, resumable: an interrupted bench rerun with the same options only runs what is
missing), `--degrees` of turn at `--spin` deg/s, and the same graph on the real frames
(`tum_reader`, the box filter opened to the whole 640x480 image, no target mesh) beside the
peer the issue names, Open3D's dense SLAM (`t.pipelines.slam`, frame to model, as its
`dense_slam.py` example) on the same frames, its ATE computed the evaluator's way (SE(3)
alignment). One figure line per number, then a Markdown table. A spin faster than the study's 2 deg/s covers the
revolution in fewer frames (less drift per degree for frame-to-frame trackers, larger steps):
say which was run when quoting it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/...`
from bench.figures import REDKITCHEN, REPO, figure  # noqa: E402

SWEEP = REPO / "graphs" / "sweep_targets.yaml"
GRAPH = REPO / "graphs" / "pose_graph.yaml"  # the sweep's graph, for the real frames
TRACKERS = "difodo,kiss_icp,rgbd_odometry,model_tracker"
TARGETS = "geo,upper_stage,cubesat,box_wing,debris,sphere"
WHOLE_IMAGE = ["box.u_min=0", "box.u_max=10000", "box.v_min=0", "box.v_max=10000", "box.z_max=20"]
LANES = (("odometry", "metrics_odometry.json"), ("pose_graph", "metrics.json"))


def sweep(
    what: Path, out: Path, sets: list[str], grid: dict[str, str], timeout: float, jobs: int = 1
) -> None:
    """`rvdslam sweep` of a sweep file or graph `what` into `out` (resuming what is there)."""
    cmd = [sys.executable, "-m", "rvdslam.runtime.cli", "sweep", str(what), "--out", str(out)]
    cmd += ["--quiet", "--timeout", str(timeout), "--jobs", str(jobs)]
    for s in sets:
        cmd += ["--set", s]
    for axis, values in grid.items():
        cmd += ["--grid", f"{axis}={values}"]
    print("#", " ".join(cmd[2:]), flush=True)
    code = subprocess.run(cmd, cwd=REPO).returncode
    if code not in (0, 1):  # 1: some point failed, which is a result
        raise SystemExit(f"rvdslam sweep exited {code}")


def results(out: Path, target: str | None = None) -> list[dict[str, Any]]:
    """One row per finished point and lane: target, tracker, lane and the lane's headline."""
    rows = []
    for point in sorted((out / "points").glob("*/point.json")):
        values = json.loads(point.read_text())["values"]
        for lane, name in LANES:
            path = point.parent / name
            if not path.is_file():
                continue
            rows.append({
                "target": target or values["camera.target"],
                "tracker": values["tracker.type"],
                "lane": lane,
                **json.loads(path.read_text())["headline"],
            })  # fmt: skip
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: a row per target and tracker, ATE and end drift without and with the graph."""
    cells: dict[tuple[str, str], dict[str, str]] = {}
    for r in rows:
        drift = f"{r['drift_trans_m'] * 1e3:.1f} mm / {r['drift_rot_deg']:.2f} deg"
        cell = cells.setdefault((r["target"], r["tracker"]), {})
        cell[r["lane"]] = f"{r['ate_rmse_m'] * 1e3:.1f} mm | {drift}"
    lines = [
        "| target | tracker | ATE | end drift | + pose graph: ATE | end drift |",
        "|---|---|---|---|---|---|",
    ]
    for (tgt, trk), c in cells.items():
        missing = "- | -"
        lines.append(f"| {tgt} | {trk} | {c.get('odometry', missing)} | "
                     f"{c.get('pose_graph', missing)} |")  # fmt: skip
    return "\n".join(lines)


def open3d_dense_slam(data: Path) -> dict[str, float]:
    """Open3D's dense SLAM on the real frames (bench/model_tracker's loop and defaults: 5 mm
    voxels, truncation 4 voxels, depth to 3 m): its ATE and end drift as headline figures."""
    import open3d as o3d

    from bench.model_tracker import open3d_slam
    from rvdslam.nodes.drivers.tum_reader import TumReader
    from rvdslam.nodes.lib import metrics, se3

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    frames = [e["frames"] for e in TumReader(path=str(data)).generate()]
    opts = argparse.Namespace(voxel=0.005, block_resolution=8, trunc=4.0, depth_max=3.0,
                              depth_diff=0.07)  # fmt: skip
    est = np.array(open3d_slam(frames, opts))
    ref = np.array([se3.inv(frames[0].gt_pose) @ f.gt_pose for f in frames])
    drift = metrics.end_drift(ref, est)
    return {"ate_rmse_m": metrics.ate(ref, est).trans_m.rmse, "drift_trans_m": drift.trans_m,
            "drift_rot_deg": drift.rot_deg}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--degrees", type=float, default=360.0, help="turn per run [deg]")
    ap.add_argument("--spin", type=float, default=2.0, help="spin rate [deg/s]")
    ap.add_argument("--motion", choices=("spin", "tumble"), default="spin")
    ap.add_argument("--targets", default=TARGETS, help="comma-separated library targets")
    ap.add_argument("--trackers", default=TRACKERS, help="comma-separated tracker types")
    ap.add_argument("--data", type=Path, default=REDKITCHEN, help="real TUM folder ('' : skip)")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "bench" / "targets")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per run [s]")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (accuracy figures only)")
    args = ap.parse_args()
    tag = f"{args.motion}-{args.spin:g}dps-{args.degrees:g}deg"
    scen = [f"camera.spin_rate_dps={args.spin}", f"camera.duration_deg={args.degrees}",
            f"camera.motion={args.motion}"]  # fmt: skip
    grid = {"camera.target": args.targets, "tracker.type": args.trackers}
    sweep(SWEEP, args.out / tag, scen, grid, args.timeout, args.jobs)
    rows = results(args.out / tag)
    if str(args.data) and (args.data / "groundtruth.txt").is_file():
        real = ["camera.type=tum_reader", f"camera.path={args.data.resolve()}", *WHOLE_IMAGE,
                "eval.gt_mesh=''"]  # fmt: skip
        kitchen = args.out / f"real-{args.data.name}"
        sweep(GRAPH, kitchen, real, {"tracker.type": args.trackers}, args.timeout, args.jobs)
        rows += results(kitchen, target=args.data.name)
        peer = open3d_dense_slam(args.data)
        rows.append({"target": args.data.name, "tracker": "open3d_dense_slam", "lane": "odometry",
                     **peer})  # fmt: skip
    else:
        print(f"# real data skipped: no groundtruth.txt in {args.data}", flush=True)
    peer_ate = {r["target"]: r["ate_rmse_m"] for r in rows if r["tracker"] == "open3d_dense_slam"}
    for r in rows:
        name = f"{r['target']}.{r['tracker']}.{r['lane']}"
        vs = r["target"] in peer_ate and r["tracker"] != "open3d_dense_slam"
        ratio = peer_ate[r["target"]] / r["ate_rmse_m"] if vs else None
        figure(f"{name}.ate_rmse", r["ate_rmse_m"] * 1e3, "mm", ratio, "open3d_dense_slam")
        figure(f"{name}.end_drift_trans", r["drift_trans_m"] * 1e3, "mm")
        figure(f"{name}.end_drift_rot", r["drift_rot_deg"], "deg")
    print(f"\n{tag}, {len(rows)} trajectories:\n\n{table(rows)}", flush=True)


if __name__ == "__main__":
    main()
