"""Running one point: `rvdslam run GRAPH --set ... --out DIR --quiet --mode lossless` in a child
process, so a crash of one point cannot take the sweep down. Its exit code, status, wall time
and (when it did not complete) the cause go into `point.json` beside the run's own files.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvdslam.runtime.files import write_text_atomic
from rvdslam.runtime.sweep.summary import failure_cause, read_json

POLL_S = 0.25  # how often a running point checks for a cancel request
GRACE_S = 30.0  # after SIGINT, how long a point may take to flush before it is killed


@dataclass
class PointJob:
    """What a point needs to run anywhere: the graph, its overrides, limits."""

    slug: str
    graph: str  # path as the client names it (absolute)
    overrides: list[str]
    values: dict[str, Any]
    timeout_s: float | None = None
    graph_text: str = ""  # sent to machines where `graph` does not exist
    cwd: str = field(default_factory=os.getcwd)  # relative paths in the graph resolve here
    fetch_outputs: bool = False


def command(python: str, graph: str | Path, overrides: list[str], out: Path) -> list[str]:
    cmd = [python, "-m", "rvdslam.runtime.cli", "run", str(graph)]
    for o in overrides:
        cmd += ["--set", o]
    return [*cmd, "--out", str(out), "--quiet", "--mode", "lossless"]


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write a JSON file atomically (a reader never sees half of it)."""
    write_text_atomic(path, json.dumps(data, indent=2, default=str))


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT (the run flushes what it has), then SIGKILL after GRACE_S."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def run_process(
    cmd: list[str],
    log: Path,
    timeout_s: float | None,
    cancelled: Callable[[], bool],
    cwd: str,
    unset: tuple[str, ...] = (),
) -> tuple[int, str | None]:
    """Run `cmd` with its output in `log` and `unset` removed from its environment;
    (exit code, `timeout`/`interrupted` or None)."""
    env = {k: v for k, v in os.environ.items() if k not in unset} | {"RERUN_ANALYTICS": "0"}
    deadline = time.monotonic() + timeout_s if timeout_s else None
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=cwd)
        try:
            while True:
                try:
                    return proc.wait(timeout=POLL_S), None
                except subprocess.TimeoutExpired:
                    pass
                if cancelled():
                    return _stop(proc), "interrupted"
                if deadline is not None and time.monotonic() > deadline:
                    return _stop(proc), "timeout"
        except BaseException:  # Ctrl-C in this thread, or the worker shutting down
            _stop(proc)
            raise


def run_in(
    job: PointJob,
    out: Path,
    cancelled: Callable[[], bool],
    python: str,
    unset: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run `job` into an empty folder `out`; returns (and writes) its `point.json` record."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    graph = job.graph
    if not Path(graph).is_file() and job.graph_text:  # another machine: the graph as sent
        graph = str(out.parent / Path(job.graph).name)
        Path(graph).write_text(job.graph_text)
    cwd = job.cwd if Path(job.cwd).is_dir() else str(out.parent)
    cmd = command(python, graph, job.overrides, out)
    record: dict[str, Any] = {
        "values": job.values,
        "overrides": job.overrides,
        "command": cmd,
        "started": time.time(),
    }
    write_json(out / "point.json", record)
    t0 = time.monotonic()
    code, status = run_process(cmd, out / "output.log", job.timeout_s, cancelled, cwd, unset)
    summary = read_json(out / "summary.json")
    status = status or (summary or {}).get("status") or "crashed"
    record.update(exit_code=code, status=status, wall_s=round(time.monotonic() - t0, 3))
    if status != "completed":
        record["cause"] = failure_cause(summary, out / "output.log")
    write_json(out / "point.json", record)
    return record


def run_here(job: PointJob, out: Path, stop: threading.Event, python: str) -> dict[str, Any]:
    """Run a point on this machine, straight into its folder in the sweep."""
    return run_in(job, out, stop.is_set, python)
