"""`rvdslam tune`: search a graph's params with Optuna (TPE) instead of running a whole grid.

Each trial is a point of the sweep machinery (`points/trial-NNNN/`, run here or on a Dask
cluster), its objective the `--metric` column of its summary. The study lives in
`optuna.db` (SQLite) in the tune folder, so a second invocation resumes: finished trials are
kept, a trial interrupted mid-run is asked again with the same params. One extra point,
`points/defaults/`, runs the graph as it is, the baseline the best trial is compared with.
Outputs: the sweep's results.csv / results.md (the best params as a ready `--set` line),
`best.json`, `plot_importance.png` (Optuna's parameter importances) and `plot_trials.png`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rvdslam.runtime.sweep.grid import Point, Sweep
from rvdslam.runtime.sweep.point import PointJob
from rvdslam.runtime.sweep.spec import SweepError
from rvdslam.runtime.sweep.summary import flatten_summary, read_json, resolve_column
from rvdslam.runtime.sweep.values import label, numeric, parse_values, yaml_value

DB = "optuna.db"


def parse_space(item: str) -> tuple[str, Any]:
    """`node.param=LOW:HIGH[:log]` (ints if both bounds are) or `node.param=A,B,C` (choices)
    -> (key, an Optuna distribution)."""
    import optuna.distributions as od

    key, eq, raw = item.partition("=")
    if not eq or "." not in key or not raw.strip():
        raise SweepError("--space", None, f"{item!r}: expected NODE.PARAM=LOW:HIGH[:log]")
    parts = raw.split(":")
    if len(parts) == 1:
        return key.strip(), od.CategoricalDistribution(parse_values(raw))
    bounds = parse_values(",".join(parts[:2]))
    log = parts[2:] == ["log"]
    if len(parts) > 3 or parts[2:] not in ([], ["log"]) or not all(numeric(b) for b in bounds):
        raise SweepError("--space", None, f"{item!r}: expected numbers LOW:HIGH, optionally :log")
    low, high = bounds
    if not low < high or (log and low <= 0):
        raise SweepError("--space", None, f"{item!r}: need LOW < HIGH (and LOW > 0 with :log)")
    if all(isinstance(b, int) for b in bounds):
        return key.strip(), od.IntDistribution(low, high, log=log)
    return key.strip(), od.FloatDistribution(float(low), float(high), log=log)


class Tune(Sweep):
    """A search over `space` (`{"node.param": distribution}`) minimising (or maximising) one
    metric column, for `trials` trials; points are the defaults and the study's trials."""

    def __init__(
        self,
        graph: str | Path,
        space: dict[str, Any],
        metric: str,
        trials: int,
        overrides: list[str] | None = None,
        out: str | Path | None = None,
        *,
        direction: str = "minimize",
        seed: int = 0,
        timeout_s: float | None = None,
    ) -> None:
        self.space, self.metric, self.trials = space, metric, trials
        self.direction, self.seed = direction, seed
        bounds = {k: _ends(d) for k, d in space.items()}
        name = f"{Path(graph).stem}-tune"
        super().__init__(
            graph,
            bounds,
            overrides or [],
            out,
            [metric],
            name=name,
            timeout_s=timeout_s,
            source="command line",
        )
        self.study: Any = None  # an optuna.Study once open_study() ran

    show_point = True  # rows are trials: name them

    @property
    def axes(self) -> list[str]:
        return list(self.space)

    # --- the study -----------------------------------------------------------------------------
    def open_study(self, fresh: bool = False) -> Any:
        """Create or load the study in the tune folder; a trial left running is asked again."""
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.out.mkdir(parents=True, exist_ok=True)
        if fresh and (self.out / DB).exists():
            (self.out / DB).unlink()
        sampler = optuna.samplers.TPESampler(seed=self.seed, constant_liar=True)
        self.study = optuna.create_study(
            storage=f"sqlite:///{(self.out / DB).resolve()}",
            study_name=self.name,
            direction="maximize" if self.direction == "maximize" else "minimize",
            sampler=sampler,
            load_if_exists=True,
        )
        self._check_same_study()
        for t in self.study.get_trials(deepcopy=False):
            if t.state == optuna.trial.TrialState.RUNNING:  # interrupted last time
                self.study.tell(t.number, state=optuna.trial.TrialState.FAIL)
                self.study.set_user_attr(f"interrupted-{t.number}", True)
                self.study.enqueue_trial(t.params, skip_if_exists=False)
        return self.study

    def _check_same_study(self) -> None:
        """The folder's study must be this one: same resolved graph (so an edited graph or a
        changed node default is noticed), overrides, metric, direction and space."""
        spec = {
            "graph": self.baseline().resolved,
            "set": self.overrides,
            "metric": self.metric,
            "direction": self.direction,
            "space": {k: repr(d) for k, d in self.space.items()},
        }
        saved = self.study.user_attrs.get("spec")
        if saved is None:
            self.study.set_user_attr("spec", spec)
        elif saved != spec:
            changed = ", ".join(k for k in spec if saved.get(k) != spec[k])
            raise SweepError(
                str(self.out),
                None,
                f"this folder holds another study (its {changed} differ)",
                "give another --out, or --force to start again",
            )

    def finished(self) -> list[Any]:
        """The trials that count: completed or failed, not those interrupted."""
        import optuna

        states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
        attrs = self.study.user_attrs
        return [
            t
            for t in self.study.get_trials(deepcopy=False, states=states)
            if not attrs.get(f"interrupted-{t.number}")
        ]

    # --- points --------------------------------------------------------------------------------
    def baseline(self) -> Point:
        """The graph as it is, its values read from the resolved graph."""
        point = Point({}, "defaults", list(self.overrides))
        self.resolve(point)
        nodes = (point.resolved or {})["nodes"]
        point.values = {
            k: nodes[k.partition(".")[0]]["params"].get(k.partition(".")[2]) for k in self.space
        }
        return point

    def trial_point(self, trial: Any) -> Point:
        return self.make_point(dict(trial.params), f"trial-{trial.number:04d}")

    def points(self) -> list[Point]:
        trials: list[Any] = self.finished() if self.study is not None else []
        if self._points is None or len(self._points) != len(trials) + 1:
            self._points = [self.baseline(), *(self.trial_point(t) for t in trials)]
        return self._points

    def validate(self) -> list[Point]:
        """The defaults and both ends of every range load; metric names a node."""
        base = self.baseline()
        low = self.make_point({k: _ends(d)[0] for k, d in self.space.items()}, "low")
        high = self.make_point({k: _ends(d)[-1] for k, d in self.space.items()}, "high")
        for p in (low, high):
            self.resolve(p)
        self.check_metrics(base.node_names)
        return [base]

    def value(self, point: Point) -> float | None:
        """The objective of a finished point: its metric column, None if not computed."""
        summary = read_json(self.point_dir(point) / "summary.json")
        if summary is None or summary.get("status") != "completed":
            return None
        flat = flatten_summary(summary)
        col = resolve_column(self.metric, flat)
        v = flat.get(col) if col else None
        return float(v) if numeric(v) and math.isfinite(v) else None

    def plots(self, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> list:
        from rvdslam.runtime.sweep.tune_report import plot_importance, plot_trials

        return [p for p in (plot_trials(self, rows), plot_importance(self)) if p]

    def markdown_extra(self, rows: list[dict[str, Any]]) -> list[str]:
        from rvdslam.runtime.sweep.tune_report import best_lines

        return best_lines(self, rows)


def _ends(dist: Any) -> list[Any]:
    choices = getattr(dist, "choices", None)
    return list(choices) if choices is not None else [dist.low, dist.high]


def trial_jobs(tune: Tune, todo: int, trials: dict[str, Any]) -> Iterator[tuple[PointJob, Path]]:
    """Ask the study for `todo` trials, lazily (each as a slot frees up)."""
    from rvdslam.runtime.sweep.runner import job_for

    for _ in range(todo):
        trial = tune.study.ask({k: d for k, d in tune.space.items()})
        point = tune.trial_point(trial)
        trials[point.slug] = (trial, point)
        yield job_for(tune, point), tune.point_dir(point)


def set_line(tune: Tune, params: dict[str, Any]) -> str:
    """The best params as arguments to `rvdslam run`."""
    sets = [*tune.overrides, *(f"{k}={yaml_value(v)}" for k, v in params.items())]
    return f"rvdslam run {tune.graph} " + " ".join(f"--set {s}" for s in sets)


__all__ = ["Tune", "label", "parse_space", "set_line", "trial_jobs"]
