"""Real time: a pipeline fed at the sensor's rate (15 and 30 Hz) in realtime mode, against the
same pipeline run losslessly on the same frames.

Per case: frames the camera sent that the tracker never took (dropped on its input or a
filter's before it), the tracker's capture-to-pose latency (p50, p99; goal p99 under two frame
periods), the pose graph's corrections (loops accepted, kept, optimisations; realtime and
lossless), and the ATE of the realtime run against the lossless one (goal: within 10 %). Each
case runs realtime in three layouts, interleaved: the camera in a process of its own (as a
device's driver runs outside the pipeline's interpreter: the scenario's renderer then takes no
GIL from the tracker, its frames cross in shared memory), the camera in the pipeline's process,
and the tracker (with the box filter) in a process of its own beside the camera's (`--camera`
picks one or two of them). A run counts only where the camera held its rate: one that runs
late is a slower camera, and its drops are those of a slower camera.

And what explains the drops and the latency: how long the source waited for the graph to
settle its first frame (the warm-up, outside the clock), how far it fell behind its clock and
the rate it held, the tracker's time per frame against the frame period, where the box
filter's and the tracker's time per frame went (queued before the node took it, on a core,
waiting for a core, blocked: the GIL), how much of a core each process's nodes need at the
rate (one GIL per process), the CPU time of the run and the machine's load average (a shared
machine's drops are upper bounds).

    python -m bench.realtime [--graph graphs/default.yaml] [--deg 30] [--viewer]
                             [--set tracker.type=model_tracker ...] [--cases TEXT]
                             [--camera apart|inside|tracker|both|all] [--variant LABEL:SETS]
                             [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from bench.figures import REDKITCHEN, REPO, figure

# the shipped arc (recorded at 15 Hz) replayed as a camera
ARC = [
    "camera.type=tum_reader",
    "camera.mode=virtual_camera",
    "camera.path=recordings/scenario-arc",
]
# (case, rate, --set overrides): the scenario rendered live, and recordings replayed as a camera
CASES: list[tuple[str, float, list[str]]] = [
    ("scenario 15 Hz", 15.0, ["camera.rate_hz=15"]),
    ("scenario 30 Hz", 30.0, ["camera.rate_hz=30"]),
    ("scenario-arc replay 15 Hz", 15.0, ARC),
    ("scenario-arc replay 30 Hz", 30.0, [*ARC, "camera.rate_hz=30"]),  # stamps rescaled
    # a 30 deg arc closes no loop: a whole revolution in 36 s does (after --deg, so it wins)
    (
        "scenario revolution 15 Hz",
        15.0,
        ["camera.rate_hz=15", "camera.spin_rate_dps=10", "camera.duration_deg=360"],
    ),
]


# a real sensor's driver runs outside the interpreter: the simulated one in a process of its
# own takes none of the pipeline's GIL (Open3D's cast_rays holds it: bench/gil.py); its frames
# cross in shared memory (runtime/shm.py)
CAMERA_APART = ("camera apart", ["camera.process=sensor"])
CAMERA_INSIDE = ("camera inside", [])
# and the tracker (with the box filter before it) in a process of its own too: the nodes of the
# pipeline's process need 0.75 of a core at 30 Hz, the tracker 0.53 of it, and they share one
# GIL (`... nodes need` figures: scenario 30 Hz, load 11-15)
TRACKER_APART = ("tracker apart", [*CAMERA_APART[1], "box.process=track", "tracker.process=track"])
LAYOUTS = {
    "apart": [CAMERA_APART],
    "inside": [CAMERA_INSIDE],
    "tracker": [TRACKER_APART],
    "both": [CAMERA_APART, CAMERA_INSIDE],
    "all": [CAMERA_APART, CAMERA_INSIDE, TRACKER_APART],
}


def run(graph: Path, overrides: list[str], mode: str, out: Path) -> dict[str, Any]:
    """One run; its summary.json plus metrics.json (empty when the graph has no evaluator) and
    the CPU seconds of the run's processes (`cpu_s`)."""
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "rvdslam", "run", str(graph), "--mode", mode, "--out", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([*cmd, *sets, "--quiet"], cwd=REPO, capture_output=True, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd + sets)} failed:\n{proc.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    metrics = out / "metrics.json"
    summary["metrics"] = json.loads(metrics.read_text()) if metrics.exists() else {}
    summary["cpu_s"] = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return summary


def without_gt_mesh(graph: Path) -> list[str]:
    """--set lines that clear every node's `gt_mesh` (a replayed recording has no target mesh
    in the run folder)."""
    nodes = yaml.safe_load(graph.read_text())["nodes"]
    return [f"{n}.gt_mesh=" for n, spec in nodes.items() if "gt_mesh" in (spec.get("params") or {})]


def with_viewer(graph: Path, folder: Path) -> Path:
    """The graph with the default graph's Rerun viewer added when it has none (saving to
    viewer.rrd, images every 15th frame), written into `folder`; else the graph itself.
    Relative inputs still resolve: recordings through the package's shipped data."""
    g = yaml.safe_load(graph.read_text())
    nodes = g["nodes"]
    if any(n.get("type") == "rerun_viewer" for n in nodes.values()):
        return graph
    frames = nodes["tracker"]["inputs"]["frames"]
    inputs = {
        "frames": frames["from"] if isinstance(frames, dict) else frames,
        "poses": "tracker/poses",
        "status": "@telemetry",
    }
    if "mapper" in nodes:
        inputs["mesh"] = "mapper/mesh"
    params = {"mode": "save", "path": "viewer.rrd", "image_every": 15, "jpeg_quality": 80}
    nodes["viewer"] = {"type": "rerun_viewer", "inputs": inputs, "params": params}
    path = folder / graph.name
    path.write_text(yaml.safe_dump(g, sort_keys=False))
    return path


def tracker_figures(case: str, rate: float, rt: dict[str, Any], ll: dict[str, Any]) -> None:
    tracker = rt["nodes"]["tracker"]
    # against what the camera sent: a filter before the tracker drops on its own input too
    sent = max(rt["nodes"]["camera"]["out"], 1)
    goal = "< 1 %" if rate <= 15 else "< 5 %"
    missed = 100 * (sent - tracker["in"]) / sent
    figure(f"{case}: frames dropped before the tracker", missed, "%", goal=goal)
    period_ms = 1000 / rate
    figure(f"{case}: pose latency p50", tracker["latency_p50_ms"], "ms")
    figure(
        f"{case}: pose latency p99",
        tracker["latency_p99_ms"],
        "ms",
        goal=f"< {2 * period_ms:.0f} ms (two frames)",
    )
    loop_figures(case, rt)
    a = rt["metrics"].get("headline", {}).get("ate_rmse_m")
    b = ll["metrics"].get("headline", {}).get("ate_rmse_m")
    if a is not None and b:
        figure(f"{case}: ATE realtime", a * 1000, "mm", ratio=b / a, peer="lossless")
        figure(f"{case}: ATE lossless", b * 1000, "mm", goal="realtime within 10 %")


def loop_figures(case: str, run: dict[str, Any]) -> None:
    """The pose graph's corrections: loops it accepted, kept (in the graph at the end) and
    the optimisations that applied them."""
    for name, node in run["nodes"].items():
        summary = node.get("summary") or {}
        if summary.get("loops_accepted") is not None:
            figure(f"{case}: {name} loops accepted", summary["loops_accepted"], "")
            figure(f"{case}: {name} loops kept", summary["loops_kept"], "")
            figure(f"{case}: {name} optimisations", summary["optimisations"], "")


def cause_figures(case: str, rate: float, rt: dict[str, Any]) -> None:
    """What the drops come from: the warm-up outside the clock, the tracker's time per frame
    against the period (over it, a frame has to go), the run's CPU time, the machine's load."""
    camera, tracker = rt["nodes"]["camera"], rt["nodes"]["tracker"]
    if camera.get("primed_s") is not None:
        figure(f"{case}: first frame settled (warm-up)", camera["primed_s"], "s")
    if camera.get("behind_max_s") is not None:  # frames it could not read in time: not drops
        figure(f"{case}: camera behind its clock (max)", camera["behind_max_s"], "s")
    figure(f"{case}: camera rate held", camera_rate(camera), "Hz", goal=f">= {0.99 * rate:.3g} Hz")
    busy_ms = 1000 * tracker["busy_s"] / max(tracker["in"], 1)
    period = f"< {1000 / rate:.0f} ms (one frame)"
    figure(f"{case}: tracker time per frame", busy_ms, "ms", goal=period)
    for name in ("box", "tracker"):
        if name in rt["nodes"]:
            latency_split(case, name, rt["nodes"][name])
    figure(f"{case}: CPU time of the realtime run", rt["cpu_s"], "s")
    figure(f"{case}: load average (1 min)", os.getloadavg()[0], "")


def camera_rate(camera: dict[str, Any]) -> float:
    """The rate the camera kept from its second frame on (the first primes the graph, outside
    the clock). A camera that runs late sends fewer frames a second than its rate: its drop
    figure is then that of a slower camera (inside at 30 Hz, quiet: 10.8 s late on a 15 s arc,
    README)."""
    primed = camera.get("primed_s") or 0.0
    span = camera["last_at"] - camera["first_at"] - primed
    intervals = camera["out"] - (2 if primed else 1)  # from the second frame if it primed
    return intervals / span if span > 0 and intervals > 0 else 0.0


def interpreter_figures(case: str, rate: float, rt: dict[str, Any], ll: dict[str, Any]) -> None:
    """How much of a core each process's nodes need at the camera's rate: their CPU per frame in
    the lossless run (every frame through every node; CPU time barely depends on the machine's
    load) times the rate, grouped by the realtime run's processes. A process's Python threads
    share one GIL, so near 1 its nodes queue behind each other on any number of cores. Sources
    are not counted (summary.json times `process` only): the scenario's renderer adds about
    13 ms a frame to the process it runs in (`python -m bench.sources`)."""
    sent = max(ll["nodes"]["camera"]["out"], 1)
    need: dict[str, float] = {}
    for name, node in ll["nodes"].items():
        if node["cpu_s"] > 0:
            process = rt["nodes"].get(name, {}).get("process") or "main"
            need[process] = need.get(process, 0.0) + node["cpu_s"] / sent * rate
    for process, cores in sorted(need.items()):
        figure(f"{case}: {process} process's nodes need", cores, "cores", goal="< 1 (one GIL)")


def latency_split(case: str, name: str, node: dict[str, Any]) -> None:
    """Where a node's share of the latency goes, per message: queued before it took the
    message, then in `process` on a core, waiting for a core, or blocked (the GIL)."""
    n = max(node["in"], 1)
    queued, busy, cpu, core = (
        1000 * node.get(k, 0.0) / n for k in ("waited_s", "busy_s", "cpu_s", "core_wait_s")
    )
    figure(f"{case}: {name} queued per frame", queued, "ms")
    figure(f"{case}: {name} on a core per frame (CPU)", cpu, "ms")
    figure(f"{case}: {name} waiting for a core", core, "ms")
    figure(f"{case}: {name} blocked (GIL) per frame", busy - cpu - core, "ms")


def main() -> None:
    args = parse_args()
    cases = list(CASES)
    if args.redkitchen.exists():  # real 640x480 frames at 30 Hz, where the shared data lies
        path = args.redkitchen.resolve()
        sets = ["camera.type=tum_reader", "camera.mode=virtual_camera", f"camera.path={path}"]
        cases.append(("redkitchen-50 replay 30 Hz", 30.0, [*sets, "box.type=depth_range"]))
    cases = [c for c in cases if not args.cases or args.cases in c[0]]
    variants = chosen_variants(args)
    with tempfile.TemporaryDirectory() as tmp:
        graph = with_viewer(args.graph, Path(tmp)) if args.viewer else args.graph
        for i, (case, rate, overrides) in enumerate(cases):
            replay = "camera.type=tum_reader" in overrides
            arc = without_gt_mesh(graph) if replay else [f"camera.duration_deg={args.deg}"]
            sets = [*arc, *overrides, *args.set]
            ll = run(graph, sets, "lossless", Path(tmp) / f"ll{i}")
            # interleaved, so that each variant sees the same spread of the machine's load
            for k in range(args.repeat):
                for label, extra in variants:
                    name = case if len(variants) == 1 else f"{case} [{label}]"
                    rt = run(graph, [*sets, *extra], "realtime", Path(tmp) / f"rt{i}-{label}-{k}")
                    tracker_figures(name, rate, rt, ll)
                    cause_figures(name, rate, rt)
                    interpreter_figures(name, rate, rt, ll)
            loop_figures(f"{case}, lossless", ll)


def chosen_variants(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The realtime runs of each case: (label, extra --set lines)."""
    variants = list(LAYOUTS[args.camera])
    for v in args.variant:
        label, _, sets = v.partition(":")
        if not label or not sets:
            raise SystemExit(f"--variant {v!r}: give LABEL:NODE.PARAM=VALUE[,NODE.PARAM=VALUE...]")
        variants.append((label, [*CAMERA_APART[1], *sets.split(",")]))
    return variants


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--graph", type=Path, default=REPO / "graphs" / "default.yaml")
    ap.add_argument("--deg", type=float, default=30.0, help="arc of the scenario cases [deg]")
    ap.add_argument("--viewer", action="store_true", help="add a viewer when the graph has none")
    ap.add_argument(
        "--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="for every run"
    )
    ap.add_argument("--cases", help="only the cases whose name contains this text")
    ap.add_argument("--redkitchen", type=Path, default=REDKITCHEN, help="its recording folder")
    ap.add_argument(
        "--camera",
        choices=tuple(LAYOUTS),
        default="all",
        help="realtime runs with the camera in a process of its own (as a device's driver), "
        "in the pipeline's, the tracker apart too, both camera layouts or all three, "
        "interleaved (default)",
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL:NODE.PARAM=VALUE[,...]",
        help="one more realtime run per case (camera apart) with these --set lines",
    )
    ap.add_argument("--repeat", type=int, default=1, help="realtime runs per variant and case")
    return ap.parse_args()


if __name__ == "__main__":
    main()
