"""Where points run: here, N at a time (`--jobs N`), or as Dask tasks on a cluster (`--cluster`).

Both executors take `PointJob`s and hand back each point's record once its folder in the sweep
holds the run's files. The runner keeps `slots` points in flight and retries a lost point.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any, Protocol

from rvdslam.runtime.sweep.point import PointJob, run_here, write_json

SCHEDULER_ENV = "RVDSLAM_DASK_SCHEDULER"


class PointExecutor(Protocol):
    def slots(self) -> int: ...  # how many points may run at once
    def submit(self, job: PointJob, out: Path) -> None: ...
    def next_done(self, timeout: float) -> tuple[PointJob, dict[str, Any]] | None: ...
    def pending(self) -> int: ...
    def cancel(self) -> None: ...  # stop every running point (they flush), drop queued ones
    def close(self) -> None: ...


class LocalExecutor:
    """Points as child processes of this one, `jobs` at a time (threads wait for them)."""

    def __init__(self, jobs: int = 1, python: str = sys.executable) -> None:
        self.jobs, self.python = max(1, jobs), python
        self.pool = ThreadPoolExecutor(self.jobs, thread_name_prefix="point")
        self.stop = threading.Event()
        self.futures: dict[Future, PointJob] = {}

    def slots(self) -> int:
        return self.jobs

    def submit(self, job: PointJob, out: Path) -> None:
        self.futures[self.pool.submit(run_here, job, out, self.stop, self.python)] = job

    def pending(self) -> int:
        return len(self.futures)

    def next_done(self, timeout: float) -> tuple[PointJob, dict[str, Any]] | None:
        """A finished point (job, record), or None after `timeout` s."""
        done, _ = wait(list(self.futures), timeout, return_when=FIRST_COMPLETED)
        if not done:
            return None
        fut = next(iter(done))
        return self.futures.pop(fut), fut.result()

    def cancel(self) -> None:
        self.stop.set()
        for fut in self.futures:
            fut.cancel()
        wait(list(self.futures))  # running points flush their outputs (SIGINT) and stop
        self.futures.clear()

    def close(self) -> None:
        self.pool.shutdown(wait=True)


def core_warning(jobs: int) -> str | None:
    """A warning when more points run at once than this machine has cores."""
    cores = os.cpu_count() or 1
    if jobs > cores:
        return (
            f"--jobs {jobs} exceeds the {cores} cores of this machine; each point may itself "
            "use several threads, so points will slow each other down"
        )
    return None


class DaskExecutor:
    """Points as Dask tasks (`distributed`): a scheduler address, or a LocalCluster here."""

    def __init__(self, address: str | None = None, workers: int = 2) -> None:
        from distributed import Client, Event

        self.cluster = None
        if address is None:
            self.cluster = local_cluster(workers)
            address = self.cluster.scheduler_address
        self.client = Client(address, set_as_default=False)
        self.event_name = f"rvdslam-sweep-cancel-{uuid.uuid4().hex}"
        self.event = Event(self.event_name, client=self.client)
        self.futures: dict[Any, tuple[PointJob, Path]] = {}

    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def submit(self, job: PointJob, out: Path) -> None:
        from rvdslam.runtime.sweep.remote import run_on_worker

        if not job.graph_text:
            job.graph_text = Path(job.graph).read_text()
        fut = self.client.submit(run_on_worker, job, self.event_name, pure=False)
        self.futures[fut] = (job, out)

    def pending(self) -> int:
        return len(self.futures)

    def next_done(self, timeout: float) -> tuple[PointJob, dict[str, Any]] | None:
        """A finished point (job, record), or None after `timeout` s."""
        fut = next((f for f in self.futures if f.done()), None)
        if fut is None:  # polled: a blocking wait here would swallow a Ctrl-C (seen in a test)
            time.sleep(timeout)
            return None
        job, out = self.futures.pop(fut)
        return job, self._collect(fut, job, out)

    def _collect(self, fut: Any, job: PointJob, out: Path) -> dict[str, Any]:
        from rvdslam.runtime.sweep.remote import unpack

        if fut.status == "finished":
            return unpack(fut.result(), out)
        exc = fut.exception()  # the worker died (KilledWorker), or the task raised
        out.mkdir(parents=True, exist_ok=True)
        record = {
            "values": job.values,
            "overrides": job.overrides,
            "status": "lost",
            "exit_code": None,
            "cause": f"{type(exc).__name__}: {exc}",
        }
        write_json(out / "point.json", record)
        return record

    def cancel(self) -> None:
        self.event.set()  # running points get SIGINT and flush; queued ones are dropped
        self.client.cancel(list(self.futures))
        self.futures.clear()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def local_cluster(workers: int) -> Any:
    """A LocalCluster of `workers` processes with one thread each (a point is a process).

    `allowed-failures: 0`: a worker lost while running a point fails that task at once; the
    sweep's runner then retries the point once (so "retried once" means once, not 1 + 3)."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        return LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        )


def make_executor(jobs: int = 1, cluster: str | None = None) -> PointExecutor:
    """`--cluster ADDRESS` (or $RVDSLAM_DASK_SCHEDULER) -> Dask; else `jobs` local points."""
    address = cluster or os.environ.get(SCHEDULER_ENV) or None
    if address:
        return DaskExecutor(address)
    return LocalExecutor(jobs)
