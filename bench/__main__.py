"""Every benchmark in one run: `python -m bench [NAME ...]` (or `make bench`).

Each bench is a script in this folder printing one line per figure (name, value, unit, and the
ratio against its peer where there is one); this runs them in turn and passes their lines on.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

from bench.figures import REPO

SUITE = [  # (script, what it measures, issue)
    ("transport", "hop latency, throughput, memory against dora-rs; runtime overhead", "runtime"),
    ("realtime", "a pipeline at 15 and 30 Hz: drops, pose latency, accuracy", "real time"),
    ("sources", "tum_reader and scenario rendering rates", "sources"),
    ("trackers", "every tracker's rate and ATE on the same frames", "trackers"),
    ("difodo_reference", "our DIFODO against MRPT's CDifodo", "trackers"),
    ("mapper", "TSDF integration rate against raw Open3D, meshing time", "mapper"),
    ("metrics", "our metrics against evo", "evaluation"),
    ("rerun_viewer", "viewer cost per frame", "viewer"),
    ("viewer", "pipeline rate with and without the viewer", "viewer"),
    ("model_tracker", "frame-to-model tracking against Open3D's dense SLAM", "model tracking"),
    ("pose_graph", "drift with and without loop closure", "drift reduction"),
    ("targets", "every tracker +- pose graph on every library target", "generalisation"),
    ("startup", "check/nodes/--help, a short DIFODO run and peak RSS, before/after", "start-up"),
    ("sweep", "an 8-point sweep with --jobs 1, --jobs 2 and on a 2-worker Dask cluster", "sweeps"),
    ("link", "bytes/s per link with and without compression; a radio link", "chaser-ground link"),
]


def main() -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "names",
        nargs="*",
        help="benches to run (default: all): " + ", ".join(n for n, _, _ in SUITE),
    )
    args = ap.parse_args()
    chosen = [b for b in SUITE if not args.names or b[0] in args.names]
    unknown = set(args.names) - {n for n, _, _ in SUITE}
    if unknown:
        ap.error(f"unknown bench {', '.join(sorted(unknown))}")
    failed = []
    for name, what, issue in chosen:
        script = REPO / "bench" / f"{name}.py"
        if not script.exists():
            print(f"# {name}: not present", flush=True)
            continue
        print(f"# {name} ({issue}): {what}", flush=True)
        t = time.monotonic()
        code = subprocess.call([sys.executable, "-m", f"bench.{name}"], cwd=REPO)
        print(
            f"# {name}: {'ok' if code == 0 else f'FAILED (exit {code})'} in "
            f"{time.monotonic() - t:.0f} s",
            flush=True,
        )
        if code:
            failed.append(name)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
