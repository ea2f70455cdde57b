"""`rvdslam tune GRAPH --space NODE.PARAM=LOW:HIGH[:log] ... --metric COLUMN --trials N`.

Exit codes (runtime/exits.py): 0 the search finished, 1 no trial completed, 2 a bad space,
metric or graph (nothing ran), 130 interrupted (run the same command again to resume).
"""

from __future__ import annotations

import argparse
import itertools
import shutil
from pathlib import Path
from typing import Any

from rvdslam.runtime.cli import add_overrides, console
from rvdslam.runtime.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from rvdslam.runtime.graph import GraphError
from rvdslam.runtime.sweep.cli import executor_arguments, interruptible, open_executor, usage_error
from rvdslam.runtime.sweep.point import PointJob
from rvdslam.runtime.sweep.runner import drive, job_for
from rvdslam.runtime.sweep.spec import SweepError
from rvdslam.runtime.sweep.tune import Tune, parse_space, trial_jobs


def run_tune(tune: Tune, executor: Any, progress: bool = True, force: bool = False) -> dict:
    """Run the defaults (once) and the trials still to do; returns the best (see best())."""
    import optuna
    from tqdm import tqdm

    from rvdslam.runtime.sweep.tune_report import best

    if force and (tune.out / "points").exists():
        shutil.rmtree(tune.out / "points")
    tune.open_study(fresh=force)
    tune.save_spec()
    base = tune.baseline()
    todo = max(0, tune.trials - len(tune.finished()))
    bar = tqdm(total=tune.trials, initial=tune.trials - todo, unit="trial", disable=not progress)
    trials: dict[str, Any] = {}

    def done(job: PointJob, record: dict[str, Any]) -> None:
        if job.slug in trials and record["status"] != "interrupted":  # interrupted: asked again
            trial, point = trials.pop(job.slug)
            value = tune.value(point)
            fail = optuna.trial.TrialState.FAIL
            tune.study.tell(trial, value) if value is not None else tune.study.tell(
                trial, state=fail
            )
            bar.update()
        tune.write_results(plots=False)  # tables now, figures at the end

    first = [] if tune.state(base) == "completed" else [(job_for(tune, base), tune.point_dir(base))]
    try:
        drive(executor, itertools.chain(first, trial_jobs(tune, todo, trials)), done)
    finally:
        bar.close()
        tune.write_results()
    return best(tune) or {}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rvdslam tune",
        description="Search a graph's params with Optuna (TPE): each trial a lossless run, here "
        "or on a Dask cluster; resumable (optuna.db in the folder); writes results.csv, "
        "results.md, best.json and plots.",
    )
    p.add_argument("graph", help="graph file (YAML)")
    p.add_argument(
        "--space",
        action="append",
        required=True,
        metavar="NODE.PARAM=LOW:HIGH[:log]",
        help="a searched param: a range (ints if both bounds are), or A,B,C choices; repeatable",
    )
    p.add_argument("--metric", required=True, help="the objective column, e.g. eval.ate_rmse_m")
    p.add_argument("--trials", type=int, default=20, help="trials in all, resumed ones included")
    p.add_argument("--maximize", action="store_true", help="maximise the metric (default: min)")
    p.add_argument("--seed", type=int, default=0, help="the sampler's seed (0)")
    add_overrides(p, "a fixed override for every trial; repeatable")
    p.add_argument("--out", type=Path, help="tune folder (default runs/sweeps/<graph>-tune)")
    p.add_argument("--force", action="store_true", help="start a new study in the folder")
    executor_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Search a graph's params with Optuna (TPE) for the best value of one metric."""
    args = build_parser().parse_args(argv)
    try:
        space = dict(parse_space(s) for s in args.space)
        direction = "maximize" if args.maximize else "minimize"
        tune = Tune(
            args.graph,
            space,
            args.metric,
            args.trials,
            args.overrides,
            args.out,
            direction=direction,
            seed=args.seed,
            timeout_s=args.timeout,
        )
        tune.validate()
        executor = open_executor(args)
    except (SweepError, GraphError) as exc:
        return usage_error(exc, "command line")
    interruptible()
    try:
        result = run_tune(tune, executor, progress=not args.quiet, force=args.force)
    except KeyboardInterrupt:
        console.print(f"interrupted; trials so far in {tune.out}; run again to resume")
        return EXIT_INTERRUPTED
    except SweepError as exc:
        return usage_error(exc, "command line")
    finally:
        executor.close()
    if not result:
        console.print(f"no trial completed; see {tune.out / 'results.md'}")
        return EXIT_FAILED
    console.print(
        f"best {result['trial']}: {args.metric} = {result['value']:.6g} "
        f"(defaults: {result['defaults_value']}); results in {tune.out / 'results.md'}\n"
        f"  {result['command']}",
        markup=False,
    )
    return EXIT_OK
