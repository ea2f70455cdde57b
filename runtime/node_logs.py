"""Per-node log files: `RUN_DIR/logs/<node>.log` (read with `rvdslam logs NODE`).

Each node logs through `rvdslam.<node>` (its `ctx.log`); a handler on the `rvdslam` logger
routes those records, and the runtime's records about a node (`node 'x' failed: ...`), to that
node's file. Every process of a run writes the files of its own nodes.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from pathlib import Path

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
ABOUT_NODE = re.compile(r"node '([^']+)'")  # the runtime's messages name the node so


def node_log_path(run_dir: Path, node: str) -> Path:
    return Path(run_dir) / "logs" / f"{node}.log"


class NodeLogs(logging.Handler):
    """Writes each record of (or about) one of `nodes` into that node's log file."""

    def __init__(self, run_dir: Path, nodes: Iterable[str]) -> None:
        super().__init__()
        self.files: dict[str, logging.FileHandler] = {}
        for node in nodes:
            path = node_log_path(run_dir, node)
            path.parent.mkdir(parents=True, exist_ok=True)
            handler = logging.FileHandler(path, delay=True)  # a quiet node leaves no file
            handler.setFormatter(logging.Formatter(FORMAT))
            self.files[node] = handler

    def _node_of(self, record: logging.LogRecord) -> str | None:
        head, _, rest = record.name.partition(".")
        if head == "rvdslam" and rest in self.files:
            return rest
        m = ABOUT_NODE.search(str(record.msg))
        return m.group(1) if m and m.group(1) in self.files else None

    def emit(self, record: logging.LogRecord) -> None:
        node = self._node_of(record)
        if node is not None:
            self.files[node].emit(record)

    def close(self) -> None:
        for handler in self.files.values():
            handler.close()
        super().close()


def attach(run_dir: Path, nodes: Iterable[str]) -> NodeLogs:
    """Start writing the per-node logs of `nodes` under `run_dir/logs/`."""
    handler = NodeLogs(run_dir, nodes)
    logging.getLogger("rvdslam").addHandler(handler)
    return handler
