"""Parameter sweeps on top of the runtime: a grid (or a search) of runs of one graph, each point
a run of its own - here, N at a time, or as Dask tasks on a cluster - resumable, tabulated.

Modules: `values` (grid values), `spec` (sweep files), `grid` (the sweep, its points and their
state), `summary` (a run's summary as columns), `point` (running one point), `remote` (a point
as a Dask task), `executors` (where points run), `runner` (the loop), `report` (tables and
plots), `tune` (Optuna search), `cli` (`rvdslam sweep`, `rvdslam tune`). The runtime knows no
domain: a row is the point's values plus the figures of its `summary.json`.
"""

from rvdslam.runtime.sweep.grid import Point, Sweep
from rvdslam.runtime.sweep.spec import SweepError, is_sweep_file, load_sweep_file, parse_grid_arg
from rvdslam.runtime.sweep.summary import flatten_summary, resolve_column

__all__ = [
    "Point",
    "Sweep",
    "SweepError",
    "flatten_summary",
    "is_sweep_file",
    "load_sweep_file",
    "parse_grid_arg",
    "resolve_column",
]
