"""Telemetry: each node's status published about once a second, and the live status table.

Statuses travel as JSON on `keys.status(run, node)` over the control session.
`rvdslam status` subscribes to one run's and shows a table of them:
state, messages in and out, rate, queue depth, drops, latency since capture, last error.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import zenoh
from rich.console import Console
from rich.live import Live
from rich.table import Table

from rvdslam.runtime import keys
from rvdslam.runtime.bus import Inlet
from rvdslam.runtime.lifecycle import NodeRunner
from rvdslam.runtime.messages import Status

PERIOD_S = 1.0


class Publisher:
    """Publishes every local node's status once a second (and once more on close)."""

    def __init__(self, session: zenoh.Session, run: str, runners: dict[str, NodeRunner]) -> None:
        self.run, self.runners = run, runners
        self._pubs = {n: session.declare_publisher(keys.status(run, n)) for n in runners}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="telemetry", daemon=True)
        self._thread.start()

    def publish(self) -> None:
        for name, runner in self.runners.items():
            status = {"run": self.run, **runner.status(), "time": time.time()}
            self._pubs[name].put(json.dumps(status))

    def _loop(self) -> None:
        while not self._stop.wait(PERIOD_S):
            self.publish()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.publish()
        for p in self._pubs.values():
            p.undeclare()


class Feed:
    """Turns every node's published status into `Status` messages for an `@telemetry` input."""

    def __init__(self, session: zenoh.Session, run: str, inlet: Inlet) -> None:
        self.inlet = inlet
        self._sub = session.declare_subscriber(keys.status(run), self._on_status)

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            s = json.loads(sample.payload.to_string())
        except ValueError:
            return
        t = float(s.get("time", time.time()))
        msg = Status(stamp=t, node=str(s.get("node", "")), state=str(s.get("state", "")), values=s)
        self.inlet.deliver(msg, {"lseq": 0, "cap": None, "sent": t})

    def close(self) -> None:
        self._sub.undeclare()


def collect(session: zenoh.Session, run: str, seconds: float) -> dict[str, dict[str, Any]]:
    """Latest status of every node of one run heard from within `seconds`, by node name."""
    latest: dict[str, dict[str, Any]] = {}
    sub = session.declare_subscriber(keys.status(run), lambda s: _store(latest, s))
    time.sleep(seconds)
    sub.undeclare()
    return latest


def _store(latest: dict[str, dict[str, Any]], sample: zenoh.Sample) -> None:
    try:
        status = json.loads(sample.payload.to_string())
    except ValueError:
        return
    run, node, _ = keys.parse(str(sample.key_expr))
    latest[node] = {**status, "run": run}


# the status table's columns, shared by `rvdslam status` and any view of the same statuses
# (the viewer's markdown table): (header, status key, format)
COLUMNS = (
    ("node", "node", "{}"),
    ("type", "type", "{}"),
    ("state", "state", "{}"),
    ("in", "in", "{}"),
    ("out", "out", "{}"),
    ("rate Hz", "rate_hz", "{:.1f}"),
    ("queue", "queue", "{}"),
    ("drops", "drops", "{}"),
    ("rejected", "rejected", "{}"),
    ("latency ms", "latency_ms", "{:.1f}"),
    ("last error", "error", "{}"),
)
_LEFT = ("node", "type", "state", "last error")


def cell(status: dict[str, Any], key: str, fmt: str) -> str:
    """One status field as table text: '-' when a number is missing, '' for missing text."""
    value = status.get(key)
    if value is None or value == "":
        return "" if key in ("type", "error") else "-"
    try:
        return fmt.format(value)
    except (TypeError, ValueError):
        return str(value)


def table(statuses: dict[str, dict[str, Any]], run: str = "") -> Table:
    """The status table of one run: a row per node."""
    t = Table(title=f"rvdslam run {run}".rstrip(), expand=False)
    for header, _, _ in COLUMNS:
        t.add_column(header, justify="left" if header in _LEFT else "right")
    now = time.time()
    for key in sorted(statuses):
        s = statuses[key]
        cells = [cell(s, k, f) for _, k, f in COLUMNS]
        cells[0] = key
        stale = now - s.get("time", now) > 3 * PERIOD_S
        state = s.get("state", "?") + (" (silent)" if stale else "")
        style = {"error": "red", "paused": "yellow", "running": "green"}.get(
            str(s.get("state")), ""
        )
        cells[2] = f"[{style}]{state}[/]" if style else state
        t.add_row(*cells)
    return t


def watch(session: zenoh.Session, run: str, console: Console | None = None) -> None:
    """Show one run's live table until Ctrl-C."""
    latest: dict[str, dict[str, Any]] = {}
    sub = session.declare_subscriber(keys.status(run), lambda s: _store(latest, s))
    try:
        with Live(table(latest, run), console=console, refresh_per_second=2) as live:
            while True:
                time.sleep(0.5)
                live.update(table(latest, run))
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
