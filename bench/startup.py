"""Start-up and memory (issue 18, point 4): the light commands, a short DIFODO run, peak RSS.

Each command runs in a fresh small parent process that reads its wall time, CPU time and
peak RSS (`resource.getrusage(RUSAGE_CHILDREN)`), so nothing of this process is counted.
"Before" is the tree at `--before` (default: the commit before the lazy imports), exported
with `git archive` and put first on PYTHONPATH, so both run in this venv on the same machine,
in one run: ratios are before / after. `check` also prints its largest import
(`python -X importtime`). The DIFODO figure is the second run of a 3-frame graph (numba's
disk cache warm, in each tree), start to exit. The main job runs in one process (no `process:`
groups), so its peak RSS is that process's; it runs over 20 and over 90 deg, to show whether
the peak grows with the run, and with `--revolution` over the whole 360 deg of
`graphs/default.yaml` (the README's figure; about 5 min per tree). `--before-path DIR` puts DIR after the before
tree on its PYTHONPATH: a library as it was then, e.g. the CUDA build of Open3D unpacked from
its wheel (`pip download open3d==0.20.0 --no-deps`, then unzip) against today's open3d-cpu.

    python -m bench.startup [--before REV] [--before-path DIR] [--repeat N] [--no-rss]
                            [--revolution]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.figures import REPO, figure

BEFORE = "57b989f"  # main before the second memory round (key frames, TSDF room, pandas)
CLI = [sys.executable, "-m", "rvdslam.runtime.cli"]
# a small parent: runs argv, prints wall [s], CPU [s] and peak RSS [MB] of it as JSON
PARENT = """
import json, resource, subprocess, sys, time
t = time.perf_counter()
code = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
wall = time.perf_counter() - t
r = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"code": code, "wall": wall, "cpu": r.ru_utime + r.ru_stime,
                  "rss_mb": r.ru_maxrss / 1024}))
"""
DIFODO_GRAPH = """name: startup-difodo
nodes:
  camera: {type: scenario, params: {frames: 3, background: false}}
  tracker: {type: difodo, inputs: {frames: camera/frames}}
  traj: {type: trajectory_writer, inputs: {poses: tracker/poses}}
"""


def measure(argv: list[str], env: dict[str, str]) -> dict[str, float]:
    """Wall, CPU and peak RSS of `argv` run from a fresh parent; exit code checked."""
    out = subprocess.run(
        [sys.executable, "-c", PARENT, *argv], env=env, capture_output=True, text=True, check=True
    )
    m = json.loads(out.stdout.strip().splitlines()[-1])
    if m["code"] != 0:
        raise SystemExit(f"{' '.join(argv)} exited {m['code']}")
    return m


def median(argv: list[str], env: dict[str, str], repeat: int) -> dict[str, float]:
    """Per key, the median over `repeat` runs."""
    runs = [measure(argv, env) for _ in range(repeat)]
    return {k: statistics.median(r[k] for r in runs) for k in ("wall", "cpu", "rss_mb")}


def largest_import(env: dict[str, str]) -> tuple[str, float]:
    """The top-level import of `rvdslam check graphs/default.yaml` that took longest [s]."""
    cmd = [sys.executable, "-X", "importtime", "-m", "rvdslam.runtime.cli", "check"]
    err = subprocess.run(
        [*cmd, str(REPO / "graphs/default.yaml")], env=env, capture_output=True, text=True
    ).stderr
    best = ("", 0.0)
    for line in err.splitlines():
        parts = line.removeprefix("import time:").split("|")
        if len(parts) == 3 and parts[1].strip().isdigit() and not parts[2].startswith("  "):
            best = max(best, (parts[2].strip(), int(parts[1]) / 1e6), key=lambda b: b[1])
    return best


ARCS_DEG = (20, 90)  # the main job's peak RSS over these arcs
REVOLUTION_DEG = 360  # graphs/default.yaml's own arc, with --revolution


def main_job_rss(env: dict[str, str], out: Path, arcs: tuple[int, ...]) -> dict[int, float]:
    """Peak RSS [MB] of `run default` per arc of `arcs`, after a 2-deg run that fills numba's
    disk cache for this tree (a first run compiles: 798 MB against 651 for the second, measured)."""
    job = [*CLI, "run", "default", "--out", str(out)]
    measure([*job, "--set", "camera.duration_deg=2"], env)
    return {
        deg: measure([*job, "--set", f"camera.duration_deg={deg}"], env)["rss_mb"] for deg in arcs
    }


def trees(before: str, tmp: Path, extra: list[str]) -> dict[str, dict[str, str]]:
    """Environments running this tree ('after') and the exported `before` tree, with the
    `extra` folders after it on its path."""
    old = tmp / "before" / "rvdslam"
    old.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", before], cwd=REPO, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
    # a second run after install reads cached bytecode; a shell that forbids writing it (some CI
    # shells set PYTHONDONTWRITEBYTECODE) would time compiling every module instead: measured
    # here, 72 of rvdslam's modules compiled on each `nodes`, 0.11 s of its CPU
    base = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    path = os.pathsep.join([str(old.parent), *extra])
    return {"after": base, "before": {**base, "PYTHONPATH": path}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default=BEFORE, help=f"git revision to compare (default {BEFORE})")
    ap.add_argument(
        "--before-path",
        action="append",
        default=[],
        metavar="DIR",
        help="a folder after the before tree on its PYTHONPATH (repeatable)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure, median (default 3)")
    ap.add_argument(
        "--no-rss", action="store_true", help="skip the main job's peak RSS (~3 min per tree)"
    )
    ap.add_argument(
        "--revolution",
        action="store_true",
        help="the main job's peak RSS over the full revolution too (~5 min more per tree)",
    )
    args = ap.parse_args()
    # others' load inflates wall time first: CPU time and the before/after ratios hold better
    figure("load average (1 min), at the start", os.getloadavg()[0], "")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        envs = trees(args.before, tmp, args.before_path)
        graph = tmp / "difodo.yaml"
        graph.write_text(DIFODO_GRAPH)
        commands = {
            "--help": ["--help"],
            "nodes": ["nodes"],
            "check": ["check", str(REPO / "graphs/default.yaml")],
            "difodo 3 frames, 2nd run": ["run", str(graph), "--out", str(tmp / "run")],
        }
        for name, argv in commands.items():
            got = {}
            for tree, env in envs.items():
                # the first run writes bytecode (and numba compiles or loads its cache)
                measure([*CLI, *argv], env)
                got[tree] = median([*CLI, *argv], env, args.repeat)
            for key, unit in (("wall", "s"), ("cpu", "s")):
                a, b = got["after"][key], got["before"][key]
                figure(
                    f"{name}: {key}",
                    a,
                    unit,
                    b / a,
                    "before",
                    "< 0.5 s wall"
                    if key == "wall" and name in ("--help", "nodes", "check")
                    else None,
                )
        for tree, env in envs.items():
            module, seconds = largest_import(env)
            figure(f"check, largest import ({tree}): {module}", seconds, "s")
        if not args.no_rss:
            arcs = (*ARCS_DEG, REVOLUTION_DEG) if args.revolution else ARCS_DEG
            rss = {t: main_job_rss(env, tmp / t, arcs) for t, env in envs.items()}
            for deg in arcs:
                figure(f"main job ({deg} deg) peak RSS, before", rss["before"][deg], "MB")
                figure(
                    f"main job ({deg} deg) peak RSS",
                    rss["after"][deg],
                    "MB",
                    rss["before"][deg] / rss["after"][deg],
                    "before",
                    "<= 600 MB",
                )
    figure("load average (1 min), at the end", os.getloadavg()[0], "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
