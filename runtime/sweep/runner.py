"""The sweep loop: keep the executor's slots busy with the points not done, retry a lost point
once, rewrite the results after every point (an interrupted sweep still leaves a table of what
finished), and on Ctrl-C stop the running points (they flush) before re-raising.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rvdslam.runtime.sweep.point import PointJob, write_json

if TYPE_CHECKING:
    from rvdslam.runtime.sweep.executors import PointExecutor
    from rvdslam.runtime.sweep.grid import Point, Sweep

ATTEMPTS = 2  # a point whose worker was lost or whose process was killed runs once more
POLL_S = 0.2  # how often the loop looks at `stop` while points run
stop = threading.Event()  # set by the command's SIGINT/SIGTERM handler: stop the sweep


def retryable(record: dict[str, Any]) -> bool:
    """Lost with its worker, or its process killed by a signal (no summary written)."""
    code = record.get("exit_code")
    killed = record.get("status") == "crashed" and isinstance(code, int) and code < 0
    return record.get("status") == "lost" or killed


def job_for(sweep: Sweep, point: Point, fetch_outputs: bool = False) -> PointJob:
    return PointJob(
        slug=point.slug,
        graph=str(sweep.graph.resolve()),
        overrides=point.overrides,
        values=point.values,
        timeout_s=sweep.timeout_s,
        fetch_outputs=fetch_outputs,
    )


def drive(
    executor: PointExecutor,
    jobs: Iterator[tuple[PointJob, Path]],
    on_done: Callable[[PointJob, dict[str, Any]], None],
) -> None:
    """Run `jobs` on `executor`, at most its slots at once; `on_done(job, record)` for each.

    `jobs` is pulled lazily, so a search can choose its next point from the results so far.
    Raises KeyboardInterrupt when a point was interrupted or on Ctrl-C, after cancelling."""
    attempts: dict[str, int] = {}
    outs: dict[str, Path] = {}
    exhausted = False
    try:
        while True:
            while not exhausted and executor.pending() < executor.slots():
                nxt = next(jobs, None)
                if nxt is None:
                    exhausted = True
                    break
                job, out = nxt
                attempts[job.slug], outs[job.slug] = 1, out
                executor.submit(job, out)
            if executor.pending() == 0:
                return
            got = executor.next_done(POLL_S)
            if stop.is_set():
                raise KeyboardInterrupt
            if got is None:
                continue
            job, record = got
            if retryable(record) and attempts[job.slug] < ATTEMPTS:
                attempts[job.slug] += 1
                executor.submit(job, outs[job.slug])
                continue
            if attempts[job.slug] > 1:
                record["attempts"] = attempts[job.slug]
                write_json(outs[job.slug] / "point.json", record)
            on_done(job, record)
            if record["status"] == "interrupted":
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        executor.cancel()
        raise


def run_sweep(
    sweep: Sweep,
    executor: PointExecutor | None = None,
    *,
    progress: bool = True,
    force: bool = False,
    redo_failed: bool = False,
    fetch_outputs: bool = False,
) -> list[dict[str, Any]]:
    """Validate, run every point not done, write the results; returns the rows."""
    from tqdm import tqdm

    from rvdslam.runtime.sweep.executors import LocalExecutor

    points = sweep.validate()
    todo = sweep.todo(force, redo_failed)
    sweep.save_spec()
    own = executor is None
    executor = executor or LocalExecutor(1, sweep.python)
    bar = tqdm(
        total=len(points), initial=len(points) - len(todo), unit="point", disable=not progress
    )
    counts = {"ok": 0, "failed": 0}

    def done(job: PointJob, record: dict[str, Any]) -> None:
        if record["status"] != "interrupted":
            counts["ok" if record["status"] == "completed" else "failed"] += 1
            bar.set_postfix(counts)
            bar.update()
            # tables now, figures at the end: redrawing an evaluator's 12 plots after every point
            # kept the loop busy 2.6 s a point outside the points (bench/sweep, --jobs 1: 76.6 s
            # for 8 points of 7.0 s); without, 0.5 s (29.8 s for 8 of 3.2 s)
            sweep.write_results(plots=False)

    jobs = ((job_for(sweep, p, fetch_outputs), sweep.point_dir(p)) for p in todo)
    try:
        drive(executor, jobs, done)
    finally:
        bar.close()
        if own:
            executor.close()
        rows = sweep.write_results()
    return rows
