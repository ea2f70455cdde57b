"""Run folders: where a run writes its resolved graph, outputs, summary and log."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

if TYPE_CHECKING:  # not at run time: `rvdslam --help` imports this module (log filter)
    from rvdslam.runtime.graph import Graph

DEFAULT_ROOT = Path("runs")
FILE_ONLY = "file_only"  # a log record with this set goes to run.log, not to the terminal


def terminal_filter(record: logging.LogRecord) -> bool:
    """For the terminal's handler: drop what the live display or the end table already show."""
    return not getattr(record, FILE_ONLY, False)


def new_run_dir(graph: str, machine: str | None = None, root: Path = DEFAULT_ROOT) -> Path:
    """`runs/<graph>/<timestamp>[-<machine>]/`, made unique if two runs start in one second."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = root / graph / (stamp + (f"-{machine}" if machine else ""))
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}.{n}")
    path.mkdir(parents=True)
    return path


def save_resolved(graph: Graph, out_dir: Path) -> Path:
    """Write the resolved graph (every param explicit) into the run folder."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "graph.yaml"
    path.write_text(yaml.safe_dump(graph.to_dict(), sort_keys=False))
    return path


def attach_log(out_dir: Path, name: str = "run.log") -> logging.Handler:
    """Mirror the rvdslam loggers into the run folder's log file."""
    handler = logging.FileHandler(out_dir / name)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger("rvdslam").addHandler(handler)
    return handler
