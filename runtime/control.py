"""Run-time control over Zenoh: `rvdslam ctl NODE CMD`, and finding the one run to address.

Each process serves a queryable per node at `keys.ctl(run, node)` on its control session (a
link of its own, so a command is answered even while data links are saturated), and one at
`keys.run_info(run, process)` that says which run, graph, machine and nodes it holds. Tools
address exactly one run: the only one active, or the one `--run` names (a run id, its start,
or a graph name); several matching is an error that lists them, and wildcards are refused.
Local runs are found in the state folder (`active`), remote ones by asking the endpoints given.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from typing import Any

import zenoh

from rvdslam.runtime import active, keys, live_params
from rvdslam.runtime.bus import open_session
from rvdslam.runtime.lifecycle import COMMANDS, NodeRunner

RESET_WAIT_S = 0.8


class RunChoiceError(Exception):
    """No run (exit 1: nothing to reach) or several (exit 2: the user must choose) match."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class ControlServer:
    """Answers lifecycle commands for the nodes of this process, and who this process is."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        runners: dict[str, NodeRunner],
        info: Callable[[], dict[str, Any]],
        process: str,
    ) -> None:
        self.run, self.runners, self._info = run, runners, info
        self._queryables = [
            session.declare_queryable(
                keys.ctl(run, name),
                zenoh.handlers.Callback(lambda q, n=name: self._answer(n, q), indirect=False),
            )
            for name in runners
        ]
        self._info_key = keys.run_info(run, process)
        self._queryables.append(
            session.declare_queryable(
                self._info_key, zenoh.handlers.Callback(self._answer_info, indirect=False)
            )
        )

    def _answer_info(self, query: zenoh.Query) -> None:
        # on this process's own key, not the query's wildcard: replies on one key are
        # consolidated to the latest, so with two process groups one of three went missing
        query.reply(self._info_key, json.dumps(self._info(), default=str))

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
        query.reply(query.key_expr, json.dumps({"run": self.run, **reply}))

    def close(self) -> None:
        for q in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()


# --- finding the run ------------------------------------------------------------------------
def group_runs(entries: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per-process entries merged per run id."""
    runs: dict[str, dict[str, Any]] = {}
    for e in entries:
        if not isinstance(e.get("run"), str):
            continue
        r = runs.setdefault(
            e["run"], {"run": e["run"], "graph": e.get("graph"), "control": [], "machines": set()}
        )
        r["control"] += list(e.get("control") or [])
        if e.get("machine"):
            r["machines"].add(e["machine"])
    return runs


def query_runs(session: zenoh.Session, timeout: float = 2.0) -> dict[str, dict[str, Any]]:
    """Runs that answer on `session` (their processes' `run_info` replies)."""
    found = []
    for reply in session.get(keys.run_info("*"), timeout=timeout):
        if reply.ok is not None:
            with contextlib.suppress(ValueError):
                found.append(json.loads(reply.ok.payload.to_string()))
    return group_runs(found)


def choose(runs: dict[str, dict[str, Any]], wanted: str | None, where: str) -> str:
    """The one run id that `wanted` (None: any) names; RunChoiceError otherwise."""
    if wanted is not None:
        keys.check_name("run", wanted)
        exact = [r for r in runs if r == wanted]
        match = exact or [r for r in runs if r.startswith(wanted) or runs[r].get("graph") == wanted]
    else:
        match = list(runs)
    if len(match) == 1:
        return match[0]
    if not match:
        known = ", ".join(sorted(runs)) or "none"
        what = f"matching {wanted!r} " if wanted else ""
        raise RunChoiceError(f"no run {what}is active {where} (active: {known})", 1)
    listed = "; ".join(f"{r} (graph {runs[r].get('graph')})" for r in sorted(match))
    raise RunChoiceError(f"{len(match)} runs match {where}: {listed}; choose one with --run", 2)


def open_run(
    wanted: str | None,
    connect: list[str] | None = None,
    security: dict[str, Any] | None = None,
) -> tuple[zenoh.Session, str]:
    """A session reaching exactly one run, and its id.

    Local runs: only the chosen run's control endpoints are connected, so this tool never
    links two runs to each other (peers gossip the endpoints they know).
    """
    if connect:
        session = open_session([], list(connect), shm=False, security=security)
        try:
            return session, choose(query_runs(session), wanted, f"at {', '.join(connect)}")
        except BaseException:
            session.close()
            raise
    runs = group_runs(active.entries())
    run = choose(runs, wanted, "on this host")
    return open_session([], runs[run]["control"], shm=False, security=security), run


def send_command(
    node: str, cmd: str, *, run: str, session: zenoh.Session, timeout: float = 3.0
) -> list[dict[str, Any]]:
    """Send a lifecycle command to one node of one run; returns its replies (one per node)."""
    if cmd not in (*COMMANDS, "status"):
        raise ValueError(f"unknown command {cmd!r}; use one of {', '.join((*COMMANDS, 'status'))}")
    keys.check_name("node", node)
    out = []
    for reply in session.get(keys.ctl(run, node), payload=cmd, timeout=timeout):
        if reply.ok is not None:
            out.append(json.loads(reply.ok.payload.to_string()))
    return out
