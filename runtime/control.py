"""Run-time control over Zenoh: `rvdslam ctl NODE CMD` and the list of active runs.

Each process serves a queryable per node at `rvdslam/<graph>/<node>/@ctl` on its control
session (a link of its own, so a command is answered even while data links are saturated).
Running processes note their control endpoint in a small file under the user's state
directory, so `rvdslam ctl` and `rvdslam status` find local runs without multicast scouting.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import zenoh

from rvdslam.runtime import live_params
from rvdslam.runtime.bus import open_session
from rvdslam.runtime.lifecycle import COMMANDS, NodeRunner

RESET_WAIT_S = 0.8


def ctl_key(graph: str, node: str) -> str:
    return f"rvdslam/{graph}/{node}/@ctl"


class ControlServer:
    """Answers lifecycle commands for the nodes of this process."""

    def __init__(self, session: zenoh.Session, graph: str, runners: dict[str, NodeRunner]) -> None:
        self.runners = runners
        self._queryables = [
            session.declare_queryable(
                ctl_key(graph, name),
                zenoh.handlers.Callback(lambda q, n=name: self._answer(n, q), indirect=False),
            )
            for name in runners
        ]

    def _answer(self, name: str, query: zenoh.Query) -> None:
        runner = self.runners[name]
        try:
            cmd = query.payload.to_string() if query.payload is not None else "status"
            cmd = cmd.strip() or "status"
            if cmd.startswith(live_params.PREFIX):  # `rvdslam param get|set`
                reply: dict[str, Any] = live_params.answer(name, runner, cmd)
            elif cmd == "status":
                reply = {"ok": True, **runner.status()}
            else:
                state = runner.command(cmd)
                applied = runner.wait_applied(RESET_WAIT_S) if cmd == "reset" else True
                reply = {
                    "ok": applied,
                    "node": name,
                    "command": cmd,
                    "state": runner.state.value,
                    "before": state,
                    "applied": applied,
                }
        except ValueError as exc:
            reply = {"ok": False, "node": name, "error": str(exc)}
        query.reply(query.key_expr, json.dumps(reply))

    def close(self) -> None:
        for q in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()


# --- active runs ----------------------------------------------------------------------------
def state_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    path = Path(base) / f"rvdslam-{os.getuid()}" / "active"
    path.mkdir(parents=True, exist_ok=True)
    return path


def register_active(graph: str, opts: Any, nodes: list[str]) -> None:
    """Note this process's control endpoint so local tools can reach it."""
    info = {
        "pid": os.getpid(),
        "graph": graph,
        "nodes": nodes,
        "out_dir": str(opts.out_dir),
        "control": opts.control_listen,
        "data": opts.listen,  # `rvdslam echo` and `hz` tap the data here
        "machine": opts.machine,
        "process": opts.process,
    }
    (state_dir() / f"{os.getpid()}.json").write_text(json.dumps(info))


def unregister_active() -> None:
    (state_dir() / f"{os.getpid()}.json").unlink(missing_ok=True)


def active_runs() -> list[dict[str, Any]]:
    """Runs on this host that are still alive."""
    runs = []
    for f in state_dir().glob("*.json"):
        try:
            info = json.loads(f.read_text())
            os.kill(int(info["pid"]), 0)
        except (OSError, ValueError, KeyError):
            f.unlink(missing_ok=True)
            continue
        runs.append(info)
    return runs


def client_session(connect: list[str] | None = None) -> zenoh.Session:
    """A session connected to the given endpoints, or to every active local run."""
    endpoints = list(connect or [])
    if not endpoints:
        for run in active_runs():
            endpoints.extend(run.get("control") or [])
    return open_session([], endpoints, shm=False)


def send_command(
    node: str,
    cmd: str,
    *,
    graph: str | None = None,
    connect: list[str] | None = None,
    timeout: float = 3.0,
    session: zenoh.Session | None = None,
) -> list[dict[str, Any]]:
    """Send a lifecycle command; returns each answering node's reply."""
    if cmd not in (*COMMANDS, "status"):
        raise ValueError(f"unknown command {cmd!r}; use one of {', '.join((*COMMANDS, 'status'))}")
    own = session is None
    session = session or client_session(connect)
    try:
        replies = session.get(ctl_key(graph or "*", node), payload=cmd, timeout=timeout)
        out = []
        for reply in replies:
            if reply.ok is not None:
                out.append(json.loads(reply.ok.payload.to_string()))
        return out
    finally:
        if own:
            session.close()
