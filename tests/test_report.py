"""What a run shows: `make run` ends with the metrics table, and leaves report.png and viewer.rrd;
`rvdslam eval` on the run's files reproduces its metrics.json; `view` without a display serves
the web viewer.

One short run of the default graph serves every test here: a 6 degree arc (45 frames) with
KISS-ICP in place of the model tracker, whose numba kernels take about a minute to compile on a
cold cache. On 3 degrees the key-frame map got two key frames and made no mesh (its weight
threshold is 2), so there was no mesh to evaluate; 6 degrees give it one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests.conftest import CLI, REPO, rvdslam

ARGS = "--set camera.duration_deg=6 --set tracker.type=kiss_icp"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """`make run` on the default graph, shortened; (run folder, its stdout)."""
    out = tmp_path_factory.mktemp("make-run") / "run"
    venv = Path(sys.executable).parents[1]
    stamp = venv / ".installed"  # installed already: make must not reinstall (-o)
    res = subprocess.run(
        ["make", "-s", "-o", str(stamp), "run", f"VENV={venv}", f"ARGS={ARGS} --out {out}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return out, res.stdout


def test_make_run_ends_with_the_metrics_table(run: tuple[Path, str]) -> None:
    out, stdout = run
    lines = stdout.rstrip().splitlines()
    start = lines.index("metrics of eval:")
    table = lines[start:]
    assert table[-1].startswith("rates: camera ") and " Hz" in table[-1]
    metrics = json.loads((out / "metrics.json").read_text())["headline"]
    text = "\n".join(table)
    for label, key in (("ate rmse", "ate_rmse_m"), ("accuracy median", "accuracy_median_m")):
        assert f"{label}" in text and f"{1000 * metrics[key]:.2f} mm" in text
    assert f"{100 * metrics['completeness']:.1f} %" in text
    assert "drift rot" in text and "lost fraction" in text


def test_the_run_leaves_a_report_and_a_viewer_recording(run: tuple[Path, str]) -> None:
    out, _ = run
    png = (out / "report.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 50_000
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert (width, height) == (1600, 900)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["nodes"]["report"]["summary"]["poses"] == 45
    assert summary["nodes"]["report"]["summary"]["rate_series"] >= 5  # telemetry reached it
    res = rvdslam("view", str(out), "--verify")
    assert res.returncode == 0, res.stdout + res.stderr


def test_eval_on_the_run_files_reproduces_its_metrics(run: tuple[Path, str]) -> None:
    out, _ = run
    report = out / "eval.json"
    res = rvdslam(
        "eval",
        *("--gt", str(out / "groundtruth.txt"), "--est", str(out / "trajectory.txt")),
        *("--mesh", str(out / "mesh.ply"), "--gt-mesh", str(out / "target.ply")),
        *("--json", str(report)),
    )
    assert res.returncode == 0, res.stderr
    live = json.loads((out / "metrics.json").read_text())["headline"]
    files = json.loads(report.read_text())["headline"]
    assert live["completeness"] is not None and live["ate_rmse_m"] > 0
    for key, value in live.items():
        if key == "lost_fraction":  # the tracker's flags are not in a TUM file
            continue
        # TUM files hold 9 decimals: the figures agree to far better than a micrometre
        assert files[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key


def test_view_without_a_display_serves_the_web_viewer(run: tuple[Path, str]) -> None:
    out, _ = run
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.Popen(
        [*CLI, "view", str(out), "--port", "19390", "--grpc-port", "19391"],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        first = [proc.stdout.readline() for _ in range(2)]
        time.sleep(1.0)  # let it start the server, which must go when `view` is stopped
    finally:
        proc.terminate()
        code = proc.wait(timeout=30)
    assert "no display here" in first[0] and "serving the web viewer instead" in first[0]
    assert first[1].startswith("serving the web viewer on http://localhost:19390/?url=")
    assert code == 130
    servers = [p for p in psutil.process_iter(["cmdline"]) if "19391" in (p.info["cmdline"] or [])]
    assert not servers, "the web viewer outlived `rvdslam view`"
