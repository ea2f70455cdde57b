"""Real time: a pipeline fed at the sensor's rate (15 and 30 Hz) in realtime mode, against the
same pipeline run losslessly on the same frames.

Per case: frames dropped at the tracker's input, the tracker's capture-to-pose latency (p50,
p99; goal p99 under two frame periods), the pose graph's accepted loops (when the graph has
one), and the ATE of the realtime run against the lossless one (goal: within 10 %).

    python -m bench.realtime [--graph graphs/pose_graph.yaml] [--deg 30]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench.figures import REDKITCHEN, REPO, figure

# (case, --set overrides): the scenario rendered live, and recordings replayed as a camera
CASES: list[tuple[str, float, list[str]]] = [
    ("scenario 15 Hz", 15.0, ["camera.rate_hz=15"]),
    ("scenario 30 Hz", 30.0, ["camera.rate_hz=30"]),
    (
        "scenario-arc replay 15 Hz",
        15.0,
        [
            "camera.type=tum_reader",
            "camera.mode=virtual_camera",
            "camera.path=recordings/scenario-arc",
            "eval.gt_mesh=",  # a recording has no target mesh
        ],
    ),
]


def run(graph: Path, overrides: list[str], mode: str, out: Path) -> dict[str, Any]:
    """One run; its summary.json plus metrics.json (empty when the graph has no evaluator)."""
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "rvdslam", "run", str(graph), "--mode", mode, "--out", str(out)]
    proc = subprocess.run([*cmd, *sets, "--quiet"], cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd + sets)} failed:\n{proc.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    metrics = out / "metrics.json"
    summary["metrics"] = json.loads(metrics.read_text()) if metrics.exists() else {}
    return summary


def tracker_figures(case: str, rate: float, rt: dict[str, Any], ll: dict[str, Any]) -> None:
    tracker = rt["nodes"]["tracker"]
    link = next(iter(tracker["links"].values()))
    emitted = max(link["emitted"], 1)
    goal = "< 1 %" if rate <= 15 else "< 5 %"
    figure(
        f"{case}: frames dropped at the tracker", 100 * link["dropped"] / emitted, "%", goal=goal
    )
    period_ms = 1000 / rate
    figure(f"{case}: pose latency p50", tracker["latency_p50_ms"], "ms")
    figure(
        f"{case}: pose latency p99",
        tracker["latency_p99_ms"],
        "ms",
        goal=f"< {2 * period_ms:.0f} ms (two frames)",
    )
    for name, node in rt["nodes"].items():
        loops = (node.get("summary") or {}).get("loops_kept")
        if loops is not None:
            figure(f"{case}: {name} loops kept", loops, "")
    a = rt["metrics"].get("headline", {}).get("ate_rmse_m")
    b = ll["metrics"].get("headline", {}).get("ate_rmse_m")
    if a is not None and b:
        figure(f"{case}: ATE realtime", a * 1000, "mm", ratio=b / a, peer="lossless")
        figure(f"{case}: ATE lossless", b * 1000, "mm", goal="realtime within 10 %")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--graph", type=Path, default=REPO / "graphs" / "pose_graph.yaml")
    ap.add_argument("--deg", type=float, default=30.0, help="arc of the scenario cases [deg]")
    args = ap.parse_args()
    cases = list(CASES)
    if (
        REDKITCHEN.exists()
    ):  # real 640x480 frames at 30 Hz, when the shared data is beside the checkout
        sets = ["camera.type=tum_reader", "camera.mode=virtual_camera", f"camera.path={REDKITCHEN}"]
        cases.append(
            ("redkitchen-50 replay 30 Hz", 30.0, [*sets, "box.type=depth_range", "eval.gt_mesh="])
        )
    with tempfile.TemporaryDirectory() as tmp:
        for i, (case, rate, overrides) in enumerate(cases):
            arc = (
                [] if "camera.type=tum_reader" in overrides else [f"camera.duration_deg={args.deg}"]
            )
            sets = [*arc, *overrides]
            rt = run(args.graph, sets, "realtime", Path(tmp) / f"rt{i}")
            ll = run(args.graph, sets, "lossless", Path(tmp) / f"ll{i}")
            tracker_figures(case, rate, rt, ll)


if __name__ == "__main__":
    main()
