"""A point as a Dask task: run it in a temporary folder on a worker and send the run folder back.

No shared file system is needed: the task gets the graph file's text with the job, and returns
every file of the run folder up to `SMALL_BYTES` (summary, metrics, logs, trajectories); bigger
ones (meshes, recordings of the viewer) only with `fetch_outputs`, else they are listed in
`point.json` as `left_on_worker` and deleted with the temporary folder. Files a point reads
(recordings) must exist on the worker at the path the graph names; when one is missing the
point fails and its cause names the worker.
"""

from __future__ import annotations

import shutil
import socket
import sys
import tempfile
from pathlib import Path
from typing import Any

from rvdslam.runtime.sweep.point import PointJob, run_in, write_json

SMALL_BYTES = 1 << 20  # 1 MiB: a 60-frame run's summary+metrics+trajectories are ~100 kB


def run_on_worker(job: PointJob, cancel_event: str) -> dict[str, Any]:
    """The task: run `job` here; {record, files: {relative path: bytes}}."""
    from distributed import Event, get_worker

    worker = get_worker()
    where = f"worker {worker.name} ({worker.address}, host {socket.gethostname()})"
    event = Event(cancel_event)
    with tempfile.TemporaryDirectory(prefix="rvdslam-point-") as tmp:
        out = Path(tmp) / "run"
        record = run_in(job, out, event.is_set, sys.executable, nanny_thread_limits())
        files, left = pack(out, job.fetch_outputs)
    record["worker"] = where
    if left:
        record["left_on_worker"] = left
    if record.get("cause"):
        record["cause"] = f"{where}: {record['cause']}"
    return {"record": record, "files": files}


def nanny_thread_limits() -> tuple[str, ...]:
    """The thread limits a Dask nanny sets for its worker (OMP/MKL/OPENBLAS_NUM_THREADS=1), to
    be lifted for a point: a process of its own, run as `--jobs` runs it. With them a point of
    bench/sweep took 8.8 s under Dask against 5.9 s under --jobs 2; without, 6.8 s and 6.9 s."""
    import dask

    environ = dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {}
    return tuple(k for k in environ if k.endswith("_NUM_THREADS"))


def pack(folder: Path, everything: bool) -> tuple[dict[str, bytes], list[str]]:
    """The files of `folder` as {relative path: bytes}; those over SMALL_BYTES only if asked."""
    files: dict[str, bytes] = {}
    left: list[str] = []
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        if everything or path.stat().st_size <= SMALL_BYTES:
            files[rel] = path.read_bytes()
        else:
            left.append(rel)
    return files, left


def unpack(result: dict[str, Any], out: Path) -> dict[str, Any]:
    """Write a task's files into the point's folder on the client; returns its record."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for rel, data in result["files"].items():
        target = out / rel
        if out.resolve() not in target.resolve().parents:  # a name such as ../x from a worker
            raise ValueError(f"refusing to write {rel!r} outside {out}")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    record = result["record"]
    write_json(out / "point.json", record)
    return record
