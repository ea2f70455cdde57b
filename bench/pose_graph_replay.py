"""The pose graph again on finished runs' odometry: a study of its params without rerunning the
trackers (the costly part of `bench/targets.py`).

    .venv/bin/python bench/pose_graph_replay.py runs/bench/targets/spin-10dps-360deg \
        --set graph.tracker_poses=anchored --jobs 2

Per finished point of a `bench/targets.py` sweep folder (or one run folder): the scenario (or
`tum_reader`: the real frames) and box filter of its resolved `graph.yaml` give the frames
again (deterministic), its `odometry.txt` is the tracker's pose of each frame (a frame
missing there was lost), and the pose graph with the
point's params plus `--set graph.PARAM=VALUE` runs over them. Prints ATE and end drift of the
odometry and of the graph, per point, as `bench/targets.py` does (SE(3) alignment).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/...`
from bench.figures import figure  # noqa: E402


def replay(point: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """The pose graph of `point`'s graph (params plus `overrides`) on its odometry."""
    from rvdslam.nodes.drivers.scenario import Scenario
    from rvdslam.nodes.drivers.tum_reader import TumReader
    from rvdslam.nodes.filters.box_filter import BoxFilter
    from rvdslam.nodes.lib import metrics, tum
    from rvdslam.nodes.lib.messages import PosedFrame
    from rvdslam.nodes.trackers.pose_graph import PoseGraph

    nodes = yaml.safe_load((point / "graph.yaml").read_text())["nodes"]
    camera, real = nodes["camera"], nodes["camera"]["type"] == "tum_reader"
    source = (TumReader if real else Scenario)(**camera.get("params", {}))
    read = source.read_frame if real else source.frame
    box = BoxFilter(**nodes["box"].get("params", {}))
    graph = PoseGraph(**{**nodes["graph"].get("params", {}), **overrides})
    stamps, poses = tum.read_trajectory(point / "odometry.txt")
    odometry = {round(float(s), 4): T for s, T in zip(stamps, poses, strict=True)}
    gt, odom, T = [], [], np.eye(4)
    for i in range(source.length()):
        frame = box.process("frames", read(i))["frames"]
        ok = round(frame.stamp, 4) in odometry
        T = odometry.get(round(frame.stamp, 4), T)
        if ok:
            gt.append(frame.gt_pose)
            odom.append(T)
        fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
        graph.process("frames", PosedFrame(**fields, pose=T, tracking_ok=ok))
    final = [m for port, m in graph.finish() if port == "trajectory" and m.tracking_ok]
    out: dict[str, Any] = {"point": point.name}
    for lane, est in (("odometry", odom), ("pose_graph", [m.T for m in final])):
        drift = metrics.end_drift(np.array(gt), np.array(est))
        out[lane] = (metrics.ate(np.array(gt), np.array(est), "se3").trans_m.rmse, drift)
    s = graph.summary()
    out["loops"] = (s["loops_kept"], s["loops_reverted"], s["keyframes"])
    out["prior"] = s["motion_prior"]
    out["tracker_steps"] = s["tracker_steps"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument(
        "sweep", type=Path, help="a bench/targets.py sweep folder (has points/) or a run"
    )
    ap.add_argument("--set", action="append", default=[], help="graph.PARAM=VALUE (YAML)")
    ap.add_argument("--only", default="", help="comma-separated substrings of point names")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    overrides = {}
    for s in args.set:
        key, _, value = s.partition("=")
        if not key.startswith("graph.") or not _:
            raise SystemExit(f"--set {s!r}: expected graph.PARAM=VALUE")
        overrides[key.removeprefix("graph.")] = yaml.safe_load(value)
    runs = [args.sweep] if (args.sweep / "odometry.txt").is_file() else []
    points = runs or sorted(p.parent for p in args.sweep.glob("points/*/odometry.txt"))
    only = [o for o in args.only.split(",") if o]
    points = [p for p in points if not only or any(o in p.name for o in only)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(replay, points, [overrides] * len(points)))
    for r in rows:
        for lane in ("odometry", "pose_graph"):
            ate, drift = r[lane]
            name = f"{r['point']}.{lane}"
            figure(f"{name}.ate_rmse", ate * 1e3, "mm")
            figure(f"{name}.end_drift", drift.trans_m * 1e3, "mm")
            figure(f"{name}.end_drift_rot", drift.rot_deg, "deg")
        print(f"#   loops kept / reverted / key frames: {r['loops']}", flush=True)
        print(f"#   motion prior: {r['prior']}", flush=True)
        print(f"#   tracker steps (no loop kept): {r['tracker_steps']}", flush=True)


if __name__ == "__main__":
    main()
