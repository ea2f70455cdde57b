"""Telemetry: each node's status published about once a second, and the live status table.

Statuses travel as JSON on `rvdslam/<graph>/<node>/@status` over the control session.
`rvdslam status` subscribes to them and shows a table of them:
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

from rvdslam.runtime.bus import Inlet
from rvdslam.runtime.lifecycle import NodeRunner
from rvdslam.runtime.messages import Status

PERIOD_S = 1.0


def status_key(graph: str, node: str) -> str:
    return f"rvdslam/{graph}/{node}/@status"


class Publisher:
    """Publishes every local node's status once a second (and once more on close)."""

    def __init__(self, session: zenoh.Session, graph: str, runners: dict[str, NodeRunner]) -> None:
        self.runners = runners
        self._pubs = {n: session.declare_publisher(status_key(graph, n)) for n in runners}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="telemetry", daemon=True)
        self._thread.start()

    def publish(self) -> None:
        for name, runner in self.runners.items():
            self._pubs[name].put(json.dumps({**runner.status(), "time": time.time()}))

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

    def __init__(self, session: zenoh.Session, graph: str, inlet: Inlet) -> None:
        self.inlet = inlet
        self._sub = session.declare_subscriber(status_key(graph, "*"), self._on_status)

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


def collect(session: zenoh.Session, graph: str | None, seconds: float) -> dict[str, dict[str, Any]]:
    """Latest status of every node heard from within `seconds`."""
    latest: dict[str, dict[str, Any]] = {}
    sub = session.declare_subscriber(status_key(graph or "*", "*"), lambda s: _store(latest, s))
    time.sleep(seconds)
    sub.undeclare()
    return latest


def _store(latest: dict[str, dict[str, Any]], sample: zenoh.Sample) -> None:
    try:
        status = json.loads(sample.payload.to_string())
    except ValueError:
        return
    graph = str(sample.key_expr).split("/")[1]
    latest[f"{graph}/{status.get('node')}"] = status


def table(statuses: dict[str, dict[str, Any]]) -> Table:
    """The status table: a row per node."""
    t = Table(title="rvdslam nodes", expand=False)
    for col in (
        "node",
        "type",
        "state",
        "in",
        "out",
        "rate Hz",
        "queue",
        "drops",
        "latency ms",
        "last error",
    ):
        t.add_column(
            col, justify="right" if col not in ("node", "type", "state", "last error") else "left"
        )
    now = time.time()
    for key in sorted(statuses):
        s = statuses[key]
        stale = now - s.get("time", now) > 3 * PERIOD_S
        state = s.get("state", "?") + (" (silent)" if stale else "")
        style = {"error": "red", "paused": "yellow", "running": "green"}.get(s.get("state"), "")
        lat = s.get("latency_ms")
        t.add_row(
            key,
            s.get("type", ""),
            f"[{style}]{state}[/]" if style else state,
            str(s.get("in", 0)),
            str(s.get("out", 0)),
            f"{s.get('rate_hz', 0):.1f}",
            str(s.get("queue", 0)),
            str(s.get("drops", 0)),
            "-" if lat is None else f"{lat:.1f}",
            s.get("error") or "",
        )
    return t


def watch(session: zenoh.Session, graph: str | None, console: Console | None = None) -> None:
    """Show the live table until Ctrl-C."""
    latest: dict[str, dict[str, Any]] = {}
    sub = session.declare_subscriber(status_key(graph or "*", "*"), lambda s: _store(latest, s))
    try:
        with Live(table(latest), console=console, refresh_per_second=2) as live:
            while True:
                time.sleep(0.5)
                live.update(table(latest))
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
