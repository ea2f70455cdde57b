"""Progress of a run on the terminal: a bar per source, and the slowest node's rate.

On a terminal it is a live rich progress display; otherwise (logs, CI) a line every 10 s.
"""

from __future__ import annotations

import logging
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from rvdslam.runtime.lifecycle import NodeRunner
from rvdslam.runtime.node import Source
from rvdslam.runtime.runs import FILE_ONLY

log = logging.getLogger("rvdslam")


class RunProgress:
    """Call `update()` now and then from the supervising loop; `close()` at the end."""

    def __init__(self, runners: dict[str, NodeRunner], enabled: bool = True) -> None:
        self.runners = runners
        self.sources = {n: r for n, r in runners.items() if isinstance(r.node, Source)}
        self.enabled = enabled and bool(self.sources)
        self.live = self.enabled and sys.stderr.isatty()
        self._last_line = time.monotonic()
        self._progress: Progress | None = None
        if self.live:
            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[note]}"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self._tasks = {
                n: self._progress.add_task(n, total=_length(r), note="")
                for n, r in self.sources.items()
            }
            self._progress.start()

    def _note(self) -> str:
        busy = [
            r
            for r in self.runners.values()
            if not isinstance(r.node, Source) and r.counters.processed
        ]
        if not busy:
            return ""
        slowest = min(busy, key=lambda r: r.counters.rate_hz())
        drops = sum(
            i.stats.dropped for r in self.runners.values() for i in r.inlets.inlets.values()
        )
        return f"slowest: {slowest.name} {slowest.counters.rate_hz():.1f} Hz" + (
            f", {drops} dropped" if drops else ""
        )

    def update(self) -> None:
        if not self.enabled:
            return
        note = self._note()
        if self._progress is not None:
            for n, r in self.sources.items():
                self._progress.update(self._tasks[n], completed=r.counters.processed, note=note)
        if time.monotonic() - self._last_line > 10:  # the log line; on a terminal, run.log only
            self._last_line = time.monotonic()
            done = ", ".join(
                f"{n} {r.counters.processed}/{_length(r) or '?'}" for n, r in self.sources.items()
            )
            log.info("progress: %s; %s", done, note, extra={FILE_ONLY: self.live})

    def close(self) -> None:
        if self._progress is not None:
            self.update()
            self._progress.stop()


def _length(runner: NodeRunner) -> int | None:
    """How many messages a source will emit, if it knows."""
    return runner.node.length() if isinstance(runner.node, Source) else None
