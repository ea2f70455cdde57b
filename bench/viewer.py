"""Viewer overhead: the pipeline's rate with and without a Rerun viewer attached, same frames.

The viewer subscribes with realtime inputs (newest only), so it can cost the pipeline only CPU,
never back-pressure; in its own process it does not even share the GIL.

    python bench/viewer.py [--frames N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.figures import REPO, figure

PIPELINE = """\
name: viewer-bench
mode: lossless
nodes:
  camera: {{type: tum_reader, params: {{path: {data}, stop: {frames}}}}}
  box: {{type: box_filter, inputs: {{frames: camera/frames}}, params: {{v_max: 380}}}}
  tracker: {{type: {tracker}, inputs: {{frames: box/frames}}}}
  mapper: {{type: tsdf, inputs: {{frames: tracker/frames}}, params: {{mesh_every_frames: 10}}}}
  traj: {{type: trajectory_writer, inputs: {{poses: tracker/poses}}}}
"""
VIEWER = """\
  viewer:
    type: rerun_viewer
    {process}
    inputs:
      frames: {{from: box/frames, mode: realtime}}
      poses: {{from: tracker/poses, mode: realtime}}
      mesh: {{from: mapper/mesh, mode: realtime}}
      status: "@telemetry"
"""


def rate(graph: str, tmp: Path, name: str, *extra: str) -> float:
    """Frames the mapper fused per second of streaming."""
    path = tmp / f"{name}.yaml"
    path.write_text(graph)
    out = tmp / name
    cmd = [sys.executable, "-m", "rvdslam.runtime.cli", "run", str(path), "--out", str(out)]
    subprocess.run([*cmd, "--quiet", *extra], cwd=REPO, check=True)
    nodes = json.loads((out / "summary.json").read_text())["nodes"]
    frames = nodes["mapper"]["in"]
    return frames / (nodes["mapper"]["last_at"] - nodes["camera"]["first_at"])


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--data", default="recordings/scenario-arc")
    ap.add_argument("--tracker", default="ground_truth")
    ap.add_argument("--repeat", type=int, default=3, help="alternating runs per variant (median)")
    args = ap.parse_args()
    base = PIPELINE.format(data=args.data, frames=args.frames, tracker=args.tracker)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rate(base, tmp, "warm-up")  # numba and file caches
        variants = {
            "plain": base,
            "same": base + VIEWER.format(process=""),
            "own": base + VIEWER.format(process="process: viewer"),
        }
        rates: dict[str, list[float]] = {k: [] for k in variants}
        for i in range(args.repeat):  # alternate, so the machine's load hits all alike
            for name, graph in variants.items():
                rates[name].append(rate(graph, tmp, f"{name}-{i}"))
        plain, same, own = (float(np.median(rates[k])) for k in ("plain", "same", "own"))
        # live: the recording replayed at its 15 Hz over realtime links, as a user watches it
        live = {
            k: rate(
                g, tmp, f"live-{k}", "--mode", "realtime", "--set", "camera.mode=virtual_camera"
            )
            for k, g in variants.items()
        }
    figure(f"pipeline rate, {args.tracker} + tsdf, no viewer", plain, "Hz")
    figure(
        "pipeline rate, viewer in the same process",
        same,
        "Hz",
        ratio=same / plain,
        peer="no viewer",
        goal=">= 0.9",
    )
    figure(
        "pipeline rate, viewer in its own process",
        own,
        "Hz",
        ratio=own / plain,
        peer="no viewer",
        goal=">= 0.9",
    )

    for key, label in (("same", "in the same process"), ("own", "in its own process")):
        figure(
            f"live 15 Hz replay, viewer {label}",
            live[key],
            "Hz",
            ratio=live[key] / live["plain"],
            peer="no viewer",
            goal=">= 0.9",
        )


if __name__ == "__main__":
    main()
