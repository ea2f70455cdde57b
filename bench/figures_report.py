"""README figure: the main job's report.png (the `report` node of graphs/default.yaml).

Runs the main job (`rvdslam run default`: one revolution, frame-to-model tracking, pose graph, key-frame TSDF) into a run folder
(default bench/build/report-run) and copies its report.png to bench/figures/report.png; with
--run-dir copies from a run that already exists. Prints the run's headline figures.

    python bench/figures_report.py [--run-dir DIR] [--args "--set camera.duration_deg=90"]
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script
from bench.figures import REPO, figure  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", type=Path, help="copy the report of this finished run")
    ap.add_argument("--args", default="", help="extra `rvdslam run` arguments")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "figures" / "report.png")
    args = ap.parse_args(argv)
    run = args.run_dir
    if run is None:
        run = REPO / "bench" / "build" / "report-run"
        if run.exists():
            shutil.rmtree(run)
        cmd = [sys.executable, "-m", "rvdslam", "run", "default", "--out", str(run)]
        code = subprocess.call(cmd + shlex.split(args.args), cwd=REPO)
        if code != 0:
            print(f"the main job failed (exit {code}): no figure", file=sys.stderr)
            return 1
    summary = json.loads((run / "summary.json").read_text())
    shutil.copyfile(run / "report.png", args.out)
    m = summary["metrics"]["eval"]
    figure("main job ATE", 1000 * m["ate_rmse_m"], "mm")
    figure("main job end drift", 1000 * m["drift_trans_m"], "mm")
    figure("main job end drift rotation", m["drift_rot_deg"], "deg")
    figure("main job mesh median error", 1000 * m["accuracy_median_m"], "mm")
    figure("main job duration", summary["duration_s"], "s")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
