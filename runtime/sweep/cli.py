"""`rvdslam sweep` (a grid) and `rvdslam tune` (a search): the command lines of the sweep package.

Exit codes (runtime/exits.py): 0 every point completed, 1 some failed, 2 bad sweep (nothing
ran), 130 interrupted (results written for what finished; run again to resume).
"""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from typing import Any

from rvdslam.runtime.cli import add_overrides, console, report_graph_error
from rvdslam.runtime.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from rvdslam.runtime.graph import GraphError
from rvdslam.runtime.sweep.grid import Sweep
from rvdslam.runtime.sweep.spec import SweepError, is_sweep_file, parse_grid_arg


def executor_arguments(p: argparse.ArgumentParser) -> None:
    """Where points run: shared by `sweep` and `tune`."""
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="points at once here (1)")
    p.add_argument(
        "--cluster",
        metavar="tcp://HOST:8786",
        help="run each point as a task of this Dask scheduler (or $RVDSLAM_DASK_SCHEDULER)",
    )
    p.add_argument(
        "--fetch-outputs",
        action="store_true",
        help="with --cluster: also bring back files over 1 MiB (meshes) from the workers",
    )
    p.add_argument("--timeout", type=float, metavar="S", help="give up on a point after S s")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `rvdslam sweep` arguments."""
    p.add_argument("graph", help="a graph file (with --grid) or a sweep file (graphs/sweep_*.yaml)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NODE.PARAM=A,B,C",
        help="an axis of the grid; repeatable (every combination runs)",
    )
    add_overrides(p, "a fixed override for every point; repeatable")
    p.add_argument("--out", type=Path, help="sweep folder (default runs/sweeps/<name>)")
    p.add_argument(
        "--metric",
        dest="metrics",
        action="append",
        default=None,
        metavar="COLUMN",
        help="column for the table and plots, e.g. eval.ate_rmse_m; repeatable "
        "(default: the metrics the graph's nodes declare)",
    )
    p.add_argument("--force", action="store_true", help="rerun every point, done or not")
    p.add_argument("--redo-failed", action="store_true", help="also rerun points whose run failed")
    p.add_argument(
        "--dry-run", action="store_true", help="validate and list the points with their state"
    )
    executor_arguments(p)


def build_sweep(args: argparse.Namespace) -> Sweep:
    grid = dict(parse_grid_arg(g) for g in args.grid)
    if is_sweep_file(args.graph):
        sweep = Sweep.from_file(args.graph, grid, args.overrides, args.out, args.metrics)
    else:
        if not grid:
            raise SweepError(
                str(args.graph),
                None,
                "a graph file needs at least one --grid NODE.PARAM=A,B,C",
                "or pass a sweep file with a grid: section",
            )
        sweep = Sweep(
            args.graph, grid, args.overrides, args.out, args.metrics, source="command line"
        )
    if args.timeout:
        sweep.timeout_s = args.timeout
    return sweep


def open_executor(args: argparse.Namespace):
    """The executor the arguments name (a warning when --jobs exceeds the cores)."""
    from rvdslam.runtime.sweep.executors import core_warning, make_executor

    if args.jobs < 1:
        raise SweepError("--jobs", None, f"{args.jobs}: give a positive number of points")
    if not args.cluster and (warning := core_warning(args.jobs)):
        console.print(f"[yellow]warning:[/] {warning}")
    return make_executor(args.jobs, args.cluster)


def interruptible() -> None:
    """Ctrl-C or SIGTERM stops the sweep between polls (the running points flush, the results
    are written); a second one raises at once. A flag, not an exception from the handler: one
    raised inside a library's `__del__` is swallowed (a Dask future's, seen in a test)."""
    from rvdslam.runtime.sweep.runner import stop

    stop.clear()

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)


def report_outcome(rows: list[dict[str, Any]], out: Path, redo: bool) -> int:
    """Print the counts and each failed point's cause; the exit code."""
    statuses = [r["status"] for r in rows]
    parts = [f"{statuses.count(s)} {s}" for s in dict.fromkeys(statuses)]
    console.print(
        f"{len(rows)} points: {', '.join(parts)}; results in {out / 'results.md'}", markup=False
    )
    failed = [r for r in rows if r["status"] != "completed"]
    for r in failed:
        console.print(f"  {r['point']}: {r['status']}: {r.get('cause') or '?'}", markup=False)
    if any(r["status"] == "failed" for r in failed) and not redo:
        console.print(
            "failed points are kept as results; --redo-failed runs them again; "
            f"logs in {out / 'points'}/<point>/output.log",
            markup=False,
        )
    return EXIT_FAILED if failed else EXIT_OK


def usage_error(exc: Exception, source: str) -> int:
    if isinstance(exc, GraphError):
        point = getattr(exc, "point", None)
        if point is not None:
            console.print(f"{source}: in sweep point {point.describe()}:", markup=False)
        report_graph_error(exc)
    else:
        console.print(f"[red]error:[/] {exc}; nothing was run", highlight=False)
    return EXIT_USAGE


def run_sweep_cli(args: argparse.Namespace) -> int:
    """`rvdslam sweep` with parsed arguments; returns the exit code."""
    source = str(args.graph) if is_sweep_file(args.graph) else "command line"
    try:
        sweep = build_sweep(args)
        points = sweep.validate()
    except (SweepError, GraphError) as exc:
        return usage_error(exc, source)
    todo = sweep.todo(args.force, args.redo_failed)
    if args.dry_run:
        for p in points:
            print(f"{'run' if p in todo else 'keep':4}  {sweep.state(p):11}  {p.slug}")
        print(f"{len(todo)} of {len(points)} points to run into {sweep.out}")
        return EXIT_OK
    try:
        executor = open_executor(args)
    except SweepError as exc:
        return usage_error(exc, source)
    if not args.quiet:
        console.print(
            f"sweep {sweep.name}: {len(points)} points, {len(points) - len(todo)} done, "
            f"{len(todo)} to run; folder {sweep.out}",
            markup=False,
        )
    interruptible()
    from rvdslam.runtime.sweep.runner import run_sweep

    try:
        rows = run_sweep(
            sweep,
            executor,
            progress=not args.quiet,
            force=args.force,
            redo_failed=args.redo_failed,
            fetch_outputs=args.fetch_outputs,
        )
    except KeyboardInterrupt:
        console.print(f"interrupted; results so far in {sweep.out}; run again to resume")
        return EXIT_INTERRUPTED
    finally:
        executor.close()
    return report_outcome(rows, sweep.out, args.redo_failed)


def main(argv: list[str] | None = None) -> int:
    """Run a graph over every combination of a grid of params: results.csv, table, plots."""
    parser = argparse.ArgumentParser(
        prog="rvdslam sweep",
        description="Run every combination of a grid of params, each point a lossless run of "
        "its own (here, N at a time, or on a Dask cluster), resumably; writes results.csv, "
        "results.md and plots.",
    )
    add_arguments(parser)
    return run_sweep_cli(parser.parse_args(argv))
