"""Parameter sweeps: run a graph over every combination of a grid, resumably, and tabulate it.

A sweep is a graph, fixed overrides (`set`) and a grid of `node.param: [values]`. Every point
of the grid (one combination) runs as its own lossless run in a child process
(`rvdslam run GRAPH --set ... --out OUT/points/<slug>/ --quiet --mode lossless`), so a crash
of one point cannot take the sweep down; its status and exit code go into its row. The runtime
knows no domain: a row is the point's grid values plus the figures of its `summary.json`.

Resuming: a point is *done*, and not run again, when its folder holds a `summary.json` with
status `completed` (or `failed`: a node failure is a result; `redo_failed` runs those again)
AND a `graph.yaml` equal to the point's resolved graph now (so editing the graph, the `set`
list or a node's defaults reruns the points it changes). Anything else - never run,
interrupted, killed (no summary), timed out, stale - is run again from an empty folder.
`force` reruns everything.

Outputs in the sweep folder: `points/<slug>/` (each a normal run folder plus `point.json`),
`results.csv` (every column), `results.md` (grid values and the chosen metrics), one
`plot_<metric>.png` per chosen numeric metric against the first grid axis (a line per
combination of the other axes), and `sweep.yaml` (what was swept). Results are rewritten
after every point, so an interrupted sweep still leaves a table of what finished.

Sweep file (YAML, `graphs/sweep_*.yaml`)::

    name: difodo-levels
    graph: default.yaml              # relative to the sweep file
    set: [camera.frames=120]         # fixed overrides, like --set
    grid: {filter.size: [3, 4, 5]}
    metrics: [eval.ate_rmse_m, filter.rate_hz]
    timeout_s: 600                   # optional, per point

Metric columns are `node.key`: the node's entry in the summary's top-level `metrics`, its
`rate_hz` (messages per second of the run: in lossless mode the pipeline's throughput),
`busy_hz` (messages per second of the node's own working time, `in / busy_s`: its speed,
though in lossless mode it includes time blocked sending downstream), `drops`, `in`, `out`,
`busy_s`, and every numeric value under its `summary` (nested keys joined by dots);
`rss_peak_mb` is the largest peak memory of the run's processes. A requested metric `node.leaf` not found as such matches the one column
`node.<...>.leaf` (e.g. `eval.ate_rmse_m` -> `eval.headline.ate_rmse_m`).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rvdslam.runtime.graph import GraphError, load_graph, parse_override
from rvdslam.runtime.registry import suggest

SWEEP_KEYS = ("name", "description", "graph", "set", "grid", "metrics", "timeout_s")
DEFAULT_ROOT = Path("runs") / "sweeps"
ROW_KEYS = ("point", "status", "exit_code", "duration_s", "wall_s")  # after the grid values
RUN_COLUMNS = ("duration_s", "exit_code", "rss_peak_mb")  # metrics not tied to a node
NODE_FIGURES = ("rate_hz", "drops", "in", "out", "busy_s")
FINAL = ("completed", "failed")  # statuses that are results, not to be run again by default
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class SweepError(Exception):
    """A sweep that must not run; names the sweep file and the field."""

    def __init__(self, file: str, fld: str | None, message: str, hint: str | None = None):
        self.file, self.field, self.message, self.hint = file, fld, message, hint
        text = f"{file}: " + (f"{fld}: " if fld else "") + message
        super().__init__(text + (f" ({hint})" if hint else ""))


# --- values ----------------------------------------------------------------------------------
def yaml_value(value: Any) -> str:
    """A value as the YAML text `--set` parses back to the same value ('3' stays a string)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text[: -len("...")].strip() if text.endswith("...") else text


def label(value: Any) -> str:
    """A short readable form of a grid value, for tables, legends and folder names."""
    if isinstance(value, float):
        return f"{value:g}"
    return value if isinstance(value, str) else yaml_value(value)


def split_values(text: str) -> list[str]:
    """`a,b,[1,2]` -> ['a', 'b', '[1,2]']: commas inside brackets or braces do not split."""
    items, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    return [*items, cur]


def parse_grid_arg(item: str) -> tuple[str, list[Any]]:
    """`--grid filter.size=3,4,5` -> ('filter.size', [3, 4, 5])."""
    key, eq, raw = item.partition("=")
    if not eq or "." not in key or not raw.strip():
        raise SweepError("--grid", None, f"{item!r}: expected NODE.PARAM=A,B,C")
    values = []
    for text in split_values(raw):
        try:
            values.append(yaml.safe_load(text) if text.strip() else "")
        except yaml.YAMLError:
            values.append(text)
    return key.strip(), values


def _numeric(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _slug_part(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+=-]+", "_", text).strip("_") or "_"


# --- summary -> flat figures ----------------------------------------------------------------------
def _leaves(d: dict[str, Any], prefix: str, out: dict[str, Any], depth: int = 5) -> None:
    for k, v in d.items():
        key = f"{prefix}.{k}"
        if isinstance(v, dict) and depth > 1:
            _leaves(v, key, out, depth - 1)
        elif (v is None or _numeric(v)) and key not in out:
            out[key] = v


def flatten_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """Figures of a run's summary.json as `node.key` columns (numbers, or None if not computed)."""
    out: dict[str, Any] = {}
    for node, m in (summary.get("metrics") or {}).items():
        if isinstance(m, dict):
            _leaves(m, node, out)
    for node, entry in (summary.get("nodes") or {}).items():
        if not isinstance(entry, dict):
            continue
        for k in NODE_FIGURES:
            if _numeric(entry.get(k)):
                out.setdefault(f"{node}.{k}", entry[k])
        busy, n = entry.get("busy_s"), entry.get("in")
        if _numeric(busy) and _numeric(n) and busy > 0 and n > 0:
            out.setdefault(f"{node}.busy_hz", round(n / busy, 3))
        if isinstance(entry.get("summary"), dict):
            _leaves(entry["summary"], node, out)
    peaks = [p.get("rss_peak_mb") for p in (summary.get("processes") or {}).values()]
    peaks = [p for p in peaks if _numeric(p)]
    if peaks:
        out["rss_peak_mb"] = max(peaks)
    return out


def resolve_column(name: str, columns: Iterable[str]) -> str | None:
    """The column a requested metric names: itself, or the one `node.<...>.leaf` column."""
    columns = list(columns)
    if name in columns:
        return name
    node, _, leaf = name.partition(".")
    found = [c for c in columns if c.startswith(node + ".") and c.endswith("." + leaf)]
    if not found:
        return None
    found.sort(key=lambda c: (c.count("."), c))
    return found[0]


# --- the sweep ---------------------------------------------------------------------------------
@dataclass
class Point:
    """One combination of the grid."""

    values: dict[str, Any]  # grid key -> value
    slug: str
    overrides: list[str]  # every --set of this point: the sweep's `set`, then the grid's
    resolved: dict[str, Any] | None = None  # the validated graph, as its run saves it
    node_names: list[str] = field(default_factory=list)

    def describe(self) -> str:
        return ", ".join(f"{k}={label(v)}" for k, v in self.values.items())


class Sweep:
    """Runs `graph` over every combination of `grid` (`{"node.param": [values]}`) into `out`.

    `overrides` are fixed `node.key=value` overrides; `metrics` the columns shown in the
    Markdown table and plotted (None: a default set). Use `points()` to see the grid,
    `validate()` to check every point's graph, `run()` to run what is not done yet.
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
        self._check_grid()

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
        merged = dict(spec["grid"])
        merged.update(grid or {})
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

    def _check_grid(self) -> None:
        if not self.grid:
            raise SweepError(
                self.source, "grid", "the grid is empty", "give NODE.PARAM: [values] axes"
            )
        for key, values in self.grid.items():
            node, dot, param = key.partition(".")
            if not dot or not node or not param or "=" in key:
                raise SweepError(self.source, "grid", f"{key!r}: expected NODE.PARAM")
            if not values:
                raise SweepError(self.source, f"grid.{key}", "no values")
            labels = [label(v) for v in values]
            dup = next((x for x in labels if labels.count(x) > 1), None)
            if dup is not None:
                raise SweepError(self.source, f"grid.{key}", f"value {dup!r} given twice")

    # --- points -----------------------------------------------------------------------------
    def points(self) -> list[Point]:
        """Every combination, the first grid axis varying slowest."""
        if self._points is not None:
            return self._points
        keys = list(self.grid)
        leaves = [k.partition(".")[2] for k in keys]

        def short(key: str, leaf: str) -> str:
            ambiguous = leaves.count(leaf) > 1 or leaf in ("type", "machine", "process")
            return key if ambiguous else leaf

        points, seen = [], set()
        for combo in itertools.product(*(self.grid[k] for k in keys)):
            values = dict(zip(keys, combo, strict=True))
            slug = "__".join(
                f"{_slug_part(short(k, leaf))}={_slug_part(label(v))}"
                for k, leaf, v in zip(keys, leaves, combo, strict=True)
            )
            if slug in seen:  # two values that read alike once made safe for a folder name
                slug += f"__{len(points)}"
            seen.add(slug)
            overrides = [*self.overrides, *(f"{k}={yaml_value(v)}" for k, v in values.items())]
            points.append(Point(values, slug, overrides))
        self._points = points
        return points

    def point_dir(self, point: Point) -> Path:
        return self.out / "points" / point.slug

    def validate(self) -> list[Point]:
        """Load every point's graph (lossless); raises GraphError for the first bad point and
        SweepError for a metric naming no node. Nothing is run."""
        for p in self.points():
            try:
                g = load_graph(self.graph, overrides=p.overrides, mode="lossless")
            except GraphError as exc:
                exc.point = p  # type: ignore[attr-defined]
                raise
            p.resolved = json.loads(json.dumps(g.to_dict()))
            p.node_names = list(g.nodes)
        names = self.points()[0].node_names
        for m in self.metrics or []:
            node = m.partition(".")[0]
            if m not in RUN_COLUMNS and m not in self.grid and node not in names:
                close = suggest(node, names)
                raise SweepError(
                    self.source,
                    "metrics",
                    f"{m!r}: no node named {node!r} in the graph",
                    f"did you mean {close!r}?" if close else f"nodes: {', '.join(names)}",
                )
        return self.points()

    # --- state of a point ---------------------------------------------------------------------
    def state(self, point: Point) -> str:
        """`pending` (never run), `stale` (graph changed since), or the run's status:
        `completed`, `failed`, `interrupted`, `crashed` (no summary), `timeout`."""
        d = self.point_dir(point)
        if not d.exists():
            return "pending"
        summary = _read_json(d / "summary.json")
        record = _read_json(d / "point.json") or {}
        if record.get("status") == "timeout":
            return "timeout"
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

    # --- running ------------------------------------------------------------------------------
    def command(self, point: Point) -> list[str]:
        cmd = [self.python, "-m", "rvdslam.runtime.cli", "run", str(self.graph)]
        for o in point.overrides:
            cmd += ["--set", o]
        return [*cmd, "--out", str(self.point_dir(point)), "--quiet", "--mode", "lossless"]

    def run_point(self, point: Point) -> dict[str, Any]:
        """Run one point in a child process from an empty folder; returns its `point.json`."""
        d = self.point_dir(point)
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        record: dict[str, Any] = {
            "values": point.values,
            "overrides": point.overrides,
            "command": self.command(point),
            "started": time.time(),
        }
        _write_json(d / "point.json", record)
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        t0 = time.monotonic()
        status = None
        with open(d / "output.log", "w") as log:
            proc = subprocess.Popen(
                record["command"], stdout=log, stderr=subprocess.STDOUT, env=env
            )
            try:
                code = proc.wait(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)  # let it flush what it has
                code = _wait_or_kill(proc, 30.0)
                status = "timeout"
            except KeyboardInterrupt:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
                code = _wait_or_kill(proc, 30.0)
                status = "interrupted"
        summary = _read_json(d / "summary.json")
        status = status or (summary.get("status") if summary else None) or "crashed"
        record.update(exit_code=code, status=status, wall_s=round(time.monotonic() - t0, 3))
        _write_json(d / "point.json", record)
        return record

    def run(
        self, progress: bool = True, force: bool = False, redo_failed: bool = False
    ) -> list[dict[str, Any]]:
        """Validate, run every point not done, write the results; returns the rows.

        Raises KeyboardInterrupt (after writing the results) when interrupted.
        """
        from tqdm import tqdm

        points = self.validate()
        todo = self.todo(force, redo_failed)
        self.out.mkdir(parents=True, exist_ok=True)
        self._save_spec()
        bar = tqdm(
            total=len(points),
            initial=len(points) - len(todo),
            unit="point",
            disable=not progress,
            dynamic_ncols=True,
        )
        counts = {"ok": 0, "failed": 0}
        try:
            for p in todo:
                bar.set_description(p.slug)
                record = self.run_point(p)
                if record["status"] == "interrupted":
                    raise KeyboardInterrupt
                counts["ok" if record["status"] == "completed" else "failed"] += 1
                bar.set_postfix(counts)
                bar.update()
                self.write_results()
        finally:
            bar.close()
            rows = self.write_results()
        return rows

    def _save_spec(self) -> None:
        spec = {
            "name": self.name,
            "graph": str(self.graph),
            "source": self.source,
            "set": self.overrides,
            "grid": self.grid,
            "metrics": self.metrics,
            "timeout_s": self.timeout_s,
        }
        (self.out / "sweep.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))

    # --- results ------------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """One row per point, from what its folder holds now."""
        rows = []
        for p in self.points():
            d = self.point_dir(p)
            summary = _read_json(d / "summary.json")
            record = _read_json(d / "point.json") or {}
            row: dict[str, Any] = dict(p.values)
            row["point"] = p.slug
            row["status"] = self.state(p)
            if summary is not None:
                row["exit_code"] = summary.get("exit_code", record.get("exit_code"))
                row["duration_s"] = summary.get("duration_s")
                for k, v in flatten_summary(summary).items():
                    row[k if k not in row else f"{k}(summary)"] = v
            else:
                row["exit_code"] = record.get("exit_code")
                row["duration_s"] = None
            row["wall_s"] = record.get("wall_s")
            rows.append(row)
        return rows

    def columns(self, rows: list[dict[str, Any]]) -> list[str]:
        cols = [*self.grid, *ROW_KEYS]
        for r in rows:
            cols += [k for k in r if k not in cols]
        return cols

    def chosen_metrics(self, rows: list[dict[str, Any]]) -> list[tuple[str, str | None]]:
        """(requested name, column) for the table and plots (column None: not found).
        Without requested metrics: the duration and every node's rate (no plots)."""
        cols = self.columns(rows)
        if self.metrics:
            return [(m, resolve_column(m, cols)) for m in self.metrics]
        rest = [c for c in cols if c not in self.grid and c not in ROW_KEYS]
        rates = [c for c in rest if c.endswith(".rate_hz")]
        return [(c, c) for c in ["duration_s", *rates]]

    def write_results(self) -> list[dict[str, Any]]:
        """Write results.csv, results.md and the plots; returns the rows."""
        rows = self.rows()
        self.out.mkdir(parents=True, exist_ok=True)
        cols = self.columns(rows)
        with open(self.out / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            for r in rows:
                w.writerow({k: "" if r.get(k) is None else r.get(k) for k in cols})
        chosen = self.chosen_metrics(rows)
        (self.out / "results.md").write_text(self.markdown(rows, chosen))
        self.plot(rows, chosen)
        return rows

    def markdown(self, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> str:
        head = [*self.grid, "status", *(m for m, _ in chosen)]
        lines = [
            f"Sweep `{self.name}` of `{self.graph}`"
            + (f" with {', '.join(f'`{o}`' for o in self.overrides)}" if self.overrides else "")
            + f": {len(rows)} points.",
            "",
            "| " + " | ".join(head) + " |",
            "|"
            + "|".join("---" if h in self.grid or h == "status" else "---:" for h in head)
            + "|",
        ]
        for r in rows:
            cells = [label(r[k]) for k in self.grid] + [str(r["status"])]
            cells += [_cell(r.get(c) if c else None) for _, c in chosen]
            lines.append("| " + " | ".join(cells) + " |")
        missing = [m for m, c in chosen if c is None]
        if missing and any(r["status"] == "completed" for r in rows):
            lines += ["", "No column for: " + ", ".join(missing) + " (see results.csv)."]
        return "\n".join(lines) + "\n"

    def plot(self, rows: list[dict[str, Any]], chosen: list[tuple[str, str | None]]) -> list[Path]:
        """One PNG per chosen numeric metric against the first grid axis."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        if not self.metrics:
            return []
        keys = list(self.grid)
        xkey, others = keys[0], keys[1:]
        xs = self.grid[xkey]
        numeric_x = all(_numeric(x) for x in xs)
        written = []
        for name, col in chosen:
            if col is None or not any(_numeric(r.get(col)) for r in rows):
                continue
            fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
            combos = list(itertools.product(*(self.grid[k] for k in others)))
            width = 0.8 / len(combos)
            for i, combo in enumerate(combos):
                sel = {k: label(v) for k, v in zip(others, combo, strict=True)}
                by_x = {
                    label(r[xkey]): r.get(col)
                    for r in rows
                    if all(label(r[k]) == v for k, v in sel.items())
                }
                ys = [by_x.get(label(x)) for x in xs]
                ys = [y if _numeric(y) else math.nan for y in ys]
                tag = ", ".join(f"{k.partition('.')[2]}={v}" for k, v in sel.items())
                if numeric_x:
                    ax.plot(xs, ys, "o-", label=tag or None)
                else:  # categories: grouped bars, not lines between unrelated values
                    pos = [j - 0.4 + width * (i + 0.5) for j in range(len(xs))]
                    ax.bar(pos, ys, width * 0.9, label=tag or None)
            if not numeric_x:
                ax.set_xticks(range(len(xs)), [label(x) for x in xs])
            ax.set_xlabel(xkey)
            ax.set_ylabel(name)
            ax.set_title(f"{self.name}: {name}")
            ax.grid(True, alpha=0.3)
            if others:
                ax.legend(fontsize="small")
            fig.tight_layout()
            path = self.out / f"plot_{_slug_part(name)}.png"
            fig.savefig(path)
            plt.close(fig)
            written.append(path)
        return written


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)


def _wait_or_kill(proc: subprocess.Popen, seconds: float) -> int:
    try:
        return proc.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()
    except KeyboardInterrupt:  # a second Ctrl-C: stop now
        proc.kill()
        return proc.wait()


# --- sweep files -------------------------------------------------------------------------------
def is_sweep_file(path: str | Path) -> bool:
    """A YAML mapping with `grid:` or `graph:` and no `nodes:`."""
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(raw, dict) and "nodes" not in raw and ("grid" in raw or "graph" in raw)


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """Read and check a sweep file; raises SweepError naming the file and the field."""
    file = str(path)
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise SweepError(file, None, f"cannot read sweep file: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise SweepError(file, None, f"YAML syntax error{where}: {exc}") from exc
    if not isinstance(raw, dict):
        raise SweepError(file, None, "a sweep file must be a mapping with graph: and grid:")
    for key in raw:
        if key not in SWEEP_KEYS:
            close = suggest(str(key), SWEEP_KEYS)
            raise SweepError(
                file,
                str(key),
                "unknown key",
                f"did you mean {close!r}?" if close else f"valid keys: {', '.join(SWEEP_KEYS)}",
            )
    graph = raw.get("graph")
    if not isinstance(graph, str) or not graph:
        raise SweepError(file, "graph", "missing: the graph file, relative to the sweep file")
    graph_path = (Path(path).parent / graph) if not Path(graph).is_absolute() else Path(graph)
    if not graph_path.is_file():
        raise SweepError(file, "graph", f"graph file not found: {graph_path}")
    name = raw.get("name", Path(path).stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9._-]+", name):
        raise SweepError(file, "name", f"{name!r}: use letters, digits, . _ -")
    sets = raw.get("set") or []
    if isinstance(sets, str):
        sets = [sets]
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise SweepError(file, "set", "a list of NODE.KEY=VALUE strings")
    for s in sets:
        try:
            parse_override(s)
        except ValueError as exc:
            raise SweepError(file, "set", str(exc)) from exc
    grid = raw.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise SweepError(file, "grid", "missing: a mapping NODE.PARAM: [values]")
    for key, values in grid.items():
        if not isinstance(values, list):
            raise SweepError(file, f"grid.{key}", f"a list of values, got {values!r}")
    metrics = raw.get("metrics")
    if metrics is not None and (
        not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics)
    ):
        raise SweepError(file, "metrics", "a list of column names such as eval.ate_rmse_m")
    timeout = raw.get("timeout_s")
    if timeout is not None and (not _numeric(timeout) or timeout <= 0):
        raise SweepError(file, "timeout_s", f"a positive number of seconds, got {timeout!r}")
    return {
        "graph": graph_path,
        "name": name,
        "set": sets,
        "grid": {str(k): v for k, v in grid.items()},
        "metrics": metrics,
        "timeout_s": timeout,
    }


# --- command line --------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `rvdslam sweep` arguments (the runtime CLI can use this for its subparser)."""
    p.add_argument("graph", help="a graph file (with --grid) or a sweep file (graphs/sweep_*.yaml)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NODE.PARAM=A,B,C",
        help="an axis of the grid; repeatable (every combination runs)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NODE.KEY=VALUE",
        help="a fixed override for every point; repeatable",
    )
    p.add_argument("--out", type=Path, help="sweep folder (default runs/sweeps/<name>)")
    p.add_argument(
        "--metric",
        dest="metrics",
        action="append",
        default=None,
        metavar="COLUMN",
        help="column for the table and plots, e.g. eval.ate_rmse_m; repeatable",
    )
    p.add_argument("--force", action="store_true", help="rerun every point, done or not")
    p.add_argument("--redo-failed", action="store_true", help="also rerun points whose run failed")
    p.add_argument(
        "--dry-run", action="store_true", help="validate and list the points with their state"
    )
    p.add_argument("--timeout", type=float, metavar="S", help="give up on a point after S s")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_sweep(args: argparse.Namespace) -> Sweep:
    grid = dict(parse_grid_arg(g) for g in args.grid)
    metrics = getattr(args, "metrics", None)
    if is_sweep_file(args.graph):
        sweep = Sweep.from_file(args.graph, grid, args.overrides, args.out, metrics)
    else:
        if not grid:
            raise SweepError(
                str(args.graph),
                None,
                "a graph file needs at least one --grid NODE.PARAM=A,B,C",
                "or pass a sweep file with a grid: section",
            )
        sweep = Sweep(args.graph, grid, args.overrides, args.out, metrics, source="command line")
    if getattr(args, "timeout", None):
        sweep.timeout_s = args.timeout
    return sweep


def run_sweep_cli(args: argparse.Namespace) -> int:
    """`rvdslam sweep`: 0 every point completed, 1 some failed, 2 bad sweep (nothing ran),
    130 interrupted (results written for what finished)."""
    from rvdslam.runtime.cli import console, report_graph_error

    force, redo = getattr(args, "force", False), getattr(args, "redo_failed", False)
    quiet = getattr(args, "quiet", False)
    source = str(args.graph) if is_sweep_file(args.graph) else "command line"
    try:
        sweep = build_sweep(args)
        points = sweep.validate()
    except SweepError as exc:
        console.print(f"[red]error:[/] {exc}; nothing was run", markup=True, highlight=False)
        return EXIT_USAGE
    except GraphError as exc:
        point = getattr(exc, "point", None)
        if point is not None:
            console.print(f"{source}: in sweep point {point.describe()}:", markup=False)
        report_graph_error(exc)
        return EXIT_USAGE
    todo = sweep.todo(force, redo)
    if getattr(args, "dry_run", False):
        for p in points:
            run = "run" if p in todo else "keep"
            print(f"{run:4}  {sweep.state(p):11}  {p.slug}")
        print(f"{len(todo)} of {len(points)} points to run into {sweep.out}")
        return EXIT_OK
    if not quiet:
        console.print(
            f"sweep {sweep.name}: {len(points)} points, {len(points) - len(todo)} done, "
            f"{len(todo)} to run; folder {sweep.out}",
            markup=False,
        )

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_term)  # like Ctrl-C: the point flushes, results written
    try:
        rows = sweep.run(progress=not quiet, force=force, redo_failed=redo)
    except KeyboardInterrupt:
        console.print(
            f"interrupted; results so far in {sweep.out}; run again to resume", markup=False
        )
        return EXIT_INTERRUPTED
    statuses = [r["status"] for r in rows]
    failed = [r for r in rows if r["status"] != "completed"]
    if not quiet:
        parts = [f"{statuses.count(s)} {s}" for s in dict.fromkeys(statuses)]
        console.print(
            f"{len(rows)} points: {', '.join(parts)}; results in {sweep.out / 'results.csv'}",
            markup=False,
        )
        kept = [r for r in failed if r["status"] == "failed"]
        if kept and not redo:
            console.print(
                f"{len(kept)} failed point(s) kept as results; --redo-failed runs them again; "
                f"logs in {sweep.out / 'points'}/<point>/output.log",
                markup=False,
            )
    return EXIT_FAILED if failed else EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """`python -m rvdslam.runtime.sweep` (the same as `rvdslam sweep`)."""
    parser = argparse.ArgumentParser(
        prog="rvdslam sweep",
        description="Run a graph over every combination of a grid of params (each point a "
        "lossless run in its own process), resumably; write results.csv, results.md and plots.",
    )
    add_arguments(parser)
    return run_sweep_cli(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
