"""A sweep: a graph, fixed overrides and a grid of `node.param: [values]`; its points and their state.

Resuming: a point is *done*, and not run again, when its folder holds a `summary.json` with
status `completed` (or `failed`: a node failure is a result; `redo_failed` runs those again)
AND a `graph.yaml` equal to the point's resolved graph now (so editing the graph, the `set`
list or a node's defaults reruns the points it changes). Anything else - never run,
interrupted, killed (no summary), timed out, stale - is run again from an empty folder.
`force` reruns everything.
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from rvdslam.runtime.graph import GraphError, load_graph
from rvdslam.runtime.registry import suggest
from rvdslam.runtime.sweep.spec import SweepError, load_sweep_file
from rvdslam.runtime.sweep.summary import read_json
from rvdslam.runtime.sweep.values import label, slug_part, yaml_value

if TYPE_CHECKING:
    from rvdslam.runtime.sweep.executors import PointExecutor

DEFAULT_ROOT = Path("runs") / "sweeps"
RUN_COLUMNS = ("duration_s", "exit_code", "rss_peak_mb")  # metrics not tied to a node
FINAL = ("completed", "failed")  # statuses that are results, not to be run again by default


@dataclass
class Point:
    """One combination of the grid (or one trial of a search)."""

    values: dict[str, Any]  # grid key -> value
    slug: str
    overrides: list[str]  # every --set of this point: the sweep's `set`, then the grid's
    resolved: dict[str, Any] | None = None  # the validated graph, as its run saves it
    node_names: list[str] = field(default_factory=list)

    def describe(self) -> str:
        return ", ".join(f"{k}={label(v)}" for k, v in self.values.items())


def _check_grid(source: str, grid: dict[str, list[Any]]) -> None:
    if not grid:
        raise SweepError(source, "grid", "the grid is empty", "give NODE.PARAM: [values] axes")
    for key, values in grid.items():
        node, dot, param = key.partition(".")
        if not dot or not node or not param or "=" in key:
            raise SweepError(source, "grid", f"{key!r}: expected NODE.PARAM")
        if not values:
            raise SweepError(source, f"grid.{key}", "no values")
        labels = [label(v) for v in values]
        dup = next((x for x in labels if labels.count(x) > 1), None)
        if dup is not None:
            raise SweepError(source, f"grid.{key}", f"value {dup!r} given twice")


class Sweep:
    """Runs `graph` over every combination of `grid` (`{"node.param": [values]}`) into `out`.

    `overrides` are fixed `node.key=value` overrides; `metrics` the columns shown in the
    Markdown table and plotted (None: the metrics the graph's nodes declare). Use `points()` to
    see the grid, `validate()` to check every point's graph, `run()` to run what is not done.
    """

    def __init__(
        self,
        graph: str | Path,
        grid: dict[str, list[Any]],
        overrides: Iterable[str] = (),
        out: str | Path | None = None,
        metrics: list[str] | None = None,
        *,
        name: str | None = None,
        timeout_s: float | None = None,
        source: str | None = None,
        python: str = sys.executable,
    ) -> None:
        self.graph = Path(graph)
        self.grid = {str(k): list(v) for k, v in grid.items()}
        self.overrides = list(overrides)
        self.metrics = list(metrics) if metrics else None
        self.name = name or f"{self.graph.stem}-sweep"
        self.out = Path(out) if out else DEFAULT_ROOT / self.name
        self.timeout_s = timeout_s
        self.source = source or "<sweep>"  # the sweep file (or --grid) for error messages
        self.python = python
        self._points: list[Point] | None = None
        self.check()

    show_point = False  # the table's rows are named by their axes' values

    def check(self) -> None:
        _check_grid(self.source, self.grid)

    @classmethod
    def from_file(
        cls,
        path: str | Path,
        grid: dict[str, list[Any]] | None = None,
        overrides: Iterable[str] = (),
        out: str | Path | None = None,
        metrics: list[str] | None = None,
    ) -> Sweep:
        """A sweep from a sweep file; `grid` axes replace or extend the file's, `overrides`
        come after its `set`, `metrics` replace its `metrics`."""
        spec = load_sweep_file(path)
        merged = {**spec["grid"], **(grid or {})}
        return cls(
            spec["graph"],
            merged,
            [*spec["set"], *overrides],
            out,
            metrics or spec["metrics"],
            name=spec["name"],
            timeout_s=spec["timeout_s"],
            source=str(path),
        )

    @property
    def axes(self) -> list[str]:
        """The swept `node.param` keys, in table order."""
        return list(self.grid)

    # --- points -----------------------------------------------------------------------------
    def points(self) -> list[Point]:
        """Every combination, the first grid axis varying slowest."""
        if self._points is None:
            self._points = [
                self.make_point(dict(zip(self.grid, c, strict=True)))
                for c in itertools.product(*self.grid.values())
            ]
            seen: set[str] = set()
            for i, p in enumerate(self._points):
                if p.slug in seen:  # two values that read alike once made safe for a folder
                    p.slug += f"__{i}"
                seen.add(p.slug)
        return self._points

    def make_point(self, values: dict[str, Any], slug: str | None = None) -> Point:
        """The point running the graph with `values` (grid key -> value) on top of `set`."""
        leaves = [k.partition(".")[2] for k in self.grid]

        def short(key: str) -> str:
            leaf = key.partition(".")[2]
            ambiguous = leaves.count(leaf) > 1 or leaf in ("type", "machine", "process")
            return key if ambiguous else leaf

        slug = slug or "__".join(
            f"{slug_part(short(k))}={slug_part(label(v))}" for k, v in values.items()
        )
        overrides = [*self.overrides, *(f"{k}={yaml_value(v)}" for k, v in values.items())]
        return Point(values, slug, overrides)

    def point_dir(self, point: Point) -> Path:
        return self.out / "points" / point.slug

    def resolve(self, point: Point) -> Point:
        """Load the point's graph (lossless); GraphError carries the point."""
        try:
            g = load_graph(self.graph, overrides=point.overrides, mode="lossless")
        except GraphError as exc:
            exc.point = point  # type: ignore[attr-defined]
            raise
        point.resolved = json.loads(json.dumps(g.to_dict()))
        point.node_names = list(g.nodes)
        return point

    def validate(self) -> list[Point]:
        """Load every point's graph; raises GraphError for the first bad point and SweepError
        for a metric naming no node. Nothing is run."""
        for p in self.points():
            self.resolve(p)
        self.check_metrics(self.points()[0].node_names)
        return self.points()

    def check_metrics(self, names: list[str]) -> None:
        for m in self.metrics or []:
            node = m.partition(".")[0]
            if m not in RUN_COLUMNS and m not in self.axes and node not in names:
                close = suggest(node, names)
                raise SweepError(
                    self.source,
                    "metrics",
                    f"{m!r}: no node named {node!r} in the graph",
                    f"did you mean {close!r}?" if close else f"nodes: {', '.join(names)}",
                )

    # --- state of a point ---------------------------------------------------------------------
    def state(self, point: Point) -> str:
        """`pending` (never run), `stale` (graph changed since), or the run's status:
        `completed`, `failed`, `interrupted`, `crashed` (no summary), `timeout`."""
        d = self.point_dir(point)
        if not d.exists():
            return "pending"
        summary = read_json(d / "summary.json")
        record = read_json(d / "point.json") or {}
        if record.get("status") in ("timeout", "lost"):
            return str(record["status"])
        if summary is None:
            return "crashed"
        if point.resolved is not None:
            try:
                saved = yaml.safe_load((d / "graph.yaml").read_text())
            except (OSError, yaml.YAMLError):
                saved = None
            if saved != point.resolved:
                return "stale"
        return str(summary.get("status", "crashed"))

    def todo(self, force: bool = False, redo_failed: bool = False) -> list[Point]:
        """The points `run()` would run."""
        keep = () if force else ("completed",) if redo_failed else FINAL
        return [p for p in self.points() if self.state(p) not in keep]

    # --- running and results --------------------------------------------------------------------
    def run(
        self,
        progress: bool = True,
        force: bool = False,
        redo_failed: bool = False,
        executor: PointExecutor | None = None,
    ) -> list[dict[str, Any]]:
        """Validate, run every point not done (on `executor`: default one at a time here),
        write the results; returns the rows. Raises KeyboardInterrupt (after writing the
        results) when interrupted."""
        from rvdslam.runtime.sweep.runner import run_sweep

        return run_sweep(self, executor, progress=progress, force=force, redo_failed=redo_failed)

    def save_spec(self) -> None:
        spec = {
            "name": self.name,
            "graph": str(self.graph),
            "source": self.source,
            "set": self.overrides,
            "grid": self.grid,
            "metrics": self.metrics,
            "timeout_s": self.timeout_s,
        }
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "sweep.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))

    def rows(self) -> list[dict[str, Any]]:
        from rvdslam.runtime.sweep.report import rows

        return rows(self)

    def plots(self, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> list:
        """The figures of the results: one per chosen metric against the first axis."""
        from rvdslam.runtime.sweep.report import plot

        return plot(self, rows, chosen)

    def markdown_extra(self, rows: list[dict[str, Any]]) -> list[str]:
        """Lines after the table (a search adds its best params)."""
        return []

    def write_results(self, plots: bool = True) -> list[dict[str, Any]]:
        """Write results.csv, results.md and (with `plots`) the plots; returns the rows."""
        from rvdslam.runtime.sweep.report import write_results

        return write_results(self, plots)
