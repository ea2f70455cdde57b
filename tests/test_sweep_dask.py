"""Sweeps on a real Dask LocalCluster of 2 worker processes: each point a task that runs
`rvdslam run` in a temporary folder on a worker and sends the run folder back."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

from rvdslam.runtime.sweep import Sweep
from rvdslam.runtime.sweep.executors import DaskExecutor, LocalExecutor
from tests.conftest import rvdslam, spawn, write_graph
from tests.test_sweep import GRAPH, read_csv, summaries

READER = """\
name: reader
nodes:
  camera: {type: tum_reader, params: {path: recordings/scenario-arc}}
  sink: {type: "tests.nodes:CountingSink", inputs: {frames: camera/frames}}
"""


@pytest.fixture(scope="module")
def cluster() -> Iterator[DaskExecutor]:
    executor = DaskExecutor(None, workers=2)  # LocalCluster: 2 processes, 1 thread each
    yield executor
    executor.close()


def test_dask_gives_the_results_of_the_sequential_sweep(
    tmp_path: Path, cluster: DaskExecutor
) -> None:
    graph = write_graph(tmp_path, GRAPH)
    grid = {"cam.count": [3], "sink.fail_at": [-1, 1]}
    runs = {}
    for name, executor in (
        ("seq", LocalExecutor(1)),
        ("jobs2", LocalExecutor(2)),
        ("dask", cluster),
    ):
        sweep = Sweep(graph, grid, ["sink.path=frames.json"], tmp_path / name, ["sink.seen"])
        rows = sweep.run(progress=False, executor=executor)
        runs[name] = [(r["point"], r["status"], r["exit_code"], r["sink.seen"]) for r in rows]
        for r in rows:
            if r["status"] == "completed":
                files = json.loads(
                    (tmp_path / name / "points" / r["point"] / "frames.json").read_text()
                )
                assert files == list(range(r["cam.count"]))
    assert runs["dask"] == runs["seq"] and runs["jobs2"] == runs["seq"]
    assert [s for _, s, _, _ in runs["seq"]] == ["completed", "failed"]
    record = json.loads(
        (tmp_path / "dask" / "points" / "count=3__fail_at=1" / "point.json").read_text()
    )
    assert record["worker"].startswith("worker ") and record["status"] == "failed"
    assert "frame 1" in record["cause"] or "fail" in record["cause"], record["cause"]
    md = (tmp_path / "dask" / "results.md").read_text()
    assert "Failed points:" in md and "`count=3__fail_at=1` (failed): worker " in md


def point_processes(worker_pid: int) -> list[psutil.Process]:
    return [c for c in psutil.Process(worker_pid).children(recursive=True) if "run" in c.cmdline()]


def test_worker_killed_mid_point_is_retried_and_the_sweep_completes(
    tmp_path: Path, cluster: DaskExecutor
) -> None:
    graph = write_graph(tmp_path, GRAPH)
    sweep = Sweep(graph, {"cam.count": [6]}, ["sink.delay_s=0.5"], tmp_path / "s", ["sink.seen"])
    pids = cluster.client.run(os.getpid)
    killed: list[int] = []

    def killer() -> None:  # kill the worker (and its point) once the point is running
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            for pid in pids.values():
                children = point_processes(pid)
                if children:
                    for c in [psutil.Process(pid), *children]:
                        c.kill()
                    killed.append(pid)
                    return
            time.sleep(0.1)

    import threading

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    rows = sweep.run(progress=False, executor=cluster)
    t.join()
    assert killed, "the point never started on a worker"
    assert [(r["status"], r["sink.seen"]) for r in rows] == [("completed", 6)]
    record = json.loads((tmp_path / "s" / "points" / "count=6" / "point.json").read_text())
    assert record["attempts"] == 2


def test_interrupted_client_resumes_without_rerunning_finished_points(
    tmp_path: Path, cluster: DaskExecutor
) -> None:
    graph = write_graph(tmp_path, GRAPH)
    out = tmp_path / "sweep"
    address = cluster.client.scheduler.address
    args = ("sweep", str(graph), "--grid", "cam.count=3,4,5,6", "--set", "sink.delay_s=0.3")
    args += ("--cluster", address, "--out", str(out))
    proc = spawn(*args)
    deadline = time.monotonic() + 120
    while len(summaries(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # Ctrl-C of the client: running tasks are cancelled
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    before = summaries(out)
    assert 2 <= len(before) < 4, before
    res = rvdslam(*args)
    assert res.returncode == 0, res.stderr
    assert f"{len(before)} done, {4 - len(before)} to run" in res.stderr
    after = summaries(out)
    assert len(after) == 4 and all(after[p] == t for p, t in before.items())
    assert [int(r["sink.seen"]) for r in read_csv(out / "results.csv")] == [3, 4, 5, 6]


def test_missing_recording_on_the_worker_fails_the_point_naming_the_worker(
    tmp_path: Path, cluster: DaskExecutor
) -> None:
    missing = tmp_path / "not-on-this-worker"
    graph = write_graph(tmp_path, READER)
    sweep = Sweep(graph, {"camera.path": [str(missing)]}, out=tmp_path / "s")
    rows = sweep.run(progress=False, executor=cluster)
    assert rows[0]["status"] == "failed", rows[0]
    cause = rows[0]["cause"]
    assert cause.startswith("worker ") and "host " in cause, cause
    assert f"{missing}: recording folder not found" in cause


def test_run_folder_travels_small_files_and_big_ones_on_request(tmp_path: Path) -> None:
    from rvdslam.runtime.sweep.remote import SMALL_BYTES, pack, unpack

    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    (run / "summary.json").write_text("{}")
    (run / "logs" / "a.log").write_text("x")
    (run / "mesh.ply").write_bytes(b"\0" * (SMALL_BYTES + 1))
    files, left = pack(run, everything=False)
    assert sorted(files) == ["logs/a.log", "summary.json"] and left == ["mesh.ply"]
    files, left = pack(run, everything=True)
    assert len(files["mesh.ply"]) == SMALL_BYTES + 1 and left == []
    out = tmp_path / "point"
    record = unpack({"record": {"status": "completed"}, "files": files}, out)
    assert record["status"] == "completed" and (out / "logs" / "a.log").read_text() == "x"
    assert json.loads((out / "point.json").read_text()) == record
    with pytest.raises(ValueError, match="outside"):
        unpack({"record": {}, "files": {"../evil": b""}}, out)
    assert not (tmp_path / "evil").exists()
