"""Sweep files (`graphs/sweep_*.yaml`) and `--grid` axes: read, checked, errors naming the field.

name: difodo-levels
graph: default.yaml              # relative to the sweep file
set: [camera.frames=120]         # fixed overrides, like --set
grid: {filter.size: [3, 4, 5]}
metrics: [eval.ate_rmse_m, filter.rate_hz]
timeout_s: 600                   # optional, per point
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from rvdslam.runtime.graph import parse_override
from rvdslam.runtime.registry import suggest
from rvdslam.runtime.sweep.values import numeric, parse_values

SWEEP_KEYS = ("name", "description", "graph", "set", "grid", "metrics", "timeout_s")


class SweepError(Exception):
    """A sweep that must not run; names the sweep file and the field."""

    def __init__(self, file: str, fld: str | None, message: str, hint: str | None = None):
        self.file, self.field, self.message, self.hint = file, fld, message, hint
        text = f"{file}: " + (f"{fld}: " if fld else "") + message
        super().__init__(text + (f" ({hint})" if hint else ""))


def parse_grid_arg(item: str) -> tuple[str, list[Any]]:
    """`--grid filter.size=3,4,5` -> ('filter.size', [3, 4, 5])."""
    key, eq, raw = item.partition("=")
    if not eq or "." not in key or not raw.strip():
        raise SweepError("--grid", None, f"{item!r}: expected NODE.PARAM=A,B,C")
    return key.strip(), parse_values(raw)


def is_sweep_file(path: str | Path) -> bool:
    """A YAML mapping with `grid:` or `graph:` and no `nodes:`."""
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(raw, dict) and "nodes" not in raw and ("grid" in raw or "graph" in raw)


def _read(file: str) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(Path(file).read_text())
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
            hint = f"did you mean {close!r}?" if close else f"valid keys: {', '.join(SWEEP_KEYS)}"
            raise SweepError(file, str(key), "unknown key", hint)
    return raw


def _graph_path(file: str, raw: dict[str, Any]) -> Path:
    graph = raw.get("graph")
    if not isinstance(graph, str) or not graph:
        raise SweepError(file, "graph", "missing: the graph file, relative to the sweep file")
    path = Path(graph) if Path(graph).is_absolute() else Path(file).parent / graph
    if not path.is_file():
        raise SweepError(file, "graph", f"graph file not found: {path}")
    return path


def _sets(file: str, raw: dict[str, Any]) -> list[str]:
    sets = raw.get("set") or []
    sets = [sets] if isinstance(sets, str) else sets
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise SweepError(file, "set", "a list of NODE.KEY=VALUE strings")
    for s in sets:
        try:
            parse_override(s)
        except ValueError as exc:
            raise SweepError(file, "set", str(exc)) from exc
    return sets


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """Read and check a sweep file; raises SweepError naming the file and the field."""
    file = str(path)
    raw = _read(file)
    graph = _graph_path(file, raw)
    name = raw.get("name", Path(path).stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9._-]+", name):
        raise SweepError(file, "name", f"{name!r}: use letters, digits, . _ -")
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
    if timeout is not None and (not numeric(timeout) or timeout <= 0):
        raise SweepError(file, "timeout_s", f"a positive number of seconds, got {timeout!r}")
    return {
        "graph": graph,
        "name": name,
        "set": _sets(file, raw),
        "grid": {str(k): v for k, v in grid.items()},
        "metrics": metrics,
        "timeout_s": timeout,
    }
