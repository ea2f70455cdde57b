"""Inspection verbs on a running graph, in the manner of `ros2 topic` and `dora`:

    rvdslam topics                      every output: type, rate, messages, subscribers
    rvdslam echo NODE/PORT [--once]     message headers and a short summary of each field
    rvdslam hz NODE/PORT                arrival rate of a topic
    rvdslam param get|set NODE.PARAM [VALUE]   a live param (see `live_params`)
    rvdslam logs NODE                   the node's log file in the run folder

Runs on this host are found in the state folder (`runtime.active`); `echo` and `hz`
subscribe to the topic on the run's data session like any remote consumer would, `topics`
reads the telemetry twice to turn output counts into rates, `param` travels on the control
link. Exit codes: 0 done, 1 no run or node answered, 2 a bad request.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from rvdslam.runtime import active, control, keys, live_params
from rvdslam.runtime.bus import open_session
from rvdslam.runtime.codec import CodecError, decode
from rvdslam.runtime.exits import EXIT_FAILED, EXIT_USAGE


class InspectError(Exception):
    """Nothing to inspect (no run, no such node); exit code and message for the user."""

    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


# --- finding the run -----------------------------------------------------------------------
def one_graph(graph: str | None) -> tuple[str, list[dict[str, Any]]]:
    """The id of the only active run (or the one `graph` names: run id or graph name) and its
    processes."""
    entries = active.entries()
    try:
        run = control.choose(control.group_runs(entries), graph, "on this host")
    except control.RunChoiceError as exc:
        raise InspectError(str(exc), exc.code) from exc
    except keys.NameRefused as exc:
        raise InspectError(str(exc), EXIT_USAGE) from exc
    return run, [e for e in entries if e.get("run") == run]


def _control_session(procs: list[dict[str, Any]]) -> Any:
    return open_session([], [e for p in procs for e in (p.get("control") or [])], shm=False)


def split_topic(topic: str) -> tuple[str, str]:
    node, sep, port = topic.partition("/")
    if not (sep and node and port) or "/" in port or "*" in topic:
        raise InspectError(f"{topic!r}: give one topic as NODE/PORT, e.g. camera/frames", 2)
    return node, port


def data_session(procs: list[dict[str, Any]]) -> Any:
    endpoints = [e for p in procs for e in (p.get("data") or [])]
    if not endpoints:
        raise InspectError("the run publishes no data endpoint (started by an older rvdslam?)")
    return open_session([], endpoints, shm=False)


# --- topics ----------------------------------------------------------------------------------
def _links(procs: list[dict[str, Any]]) -> tuple[dict[str, str], dict[str, list[str]]]:
    """topic -> message type, and topic -> subscribers, from the run's resolved graph.yaml.

    Subscribers come from the file itself; a type needs the node class, and is '?' when it
    cannot be imported here (a plug-in only the run's environment has).
    """
    import yaml

    from rvdslam.runtime.registry import UnknownNodeType, resolve

    types: dict[str, str] = {}
    subscribers: dict[str, list[str]] = {}
    for p in procs:
        path = Path(str(p.get("out_dir", ""))) / "graph.yaml"
        try:
            nodes = (yaml.safe_load(path.read_text()) or {}).get("nodes") or {}
        except (OSError, yaml.YAMLError):
            continue
        for name, spec in nodes.items():
            for port, src in (spec.get("inputs") or {}).items():
                src = src.get("from") if isinstance(src, dict) else src
                subscribers.setdefault(str(src), []).append(f"{name}.{port}")
            try:
                cls = resolve(str(spec.get("type")), [path.parent])
            except (UnknownNodeType, ImportError, TypeError):
                continue
            for port, msg_type in cls.outputs.items():
                types[f"{name}/{port}"] = msg_type.__name__
        break
    return types, subscribers


def _status_samples(graph: str, procs: list[dict[str, Any]], seconds: float) -> dict:
    """node -> [(time, outputs)] heard within `seconds` (telemetry: about once a second)."""
    samples: dict[str, list[tuple[float, dict[str, int]]]] = {}
    lock = threading.Lock()

    def store(sample: Any) -> None:
        try:
            s = json.loads(sample.payload.to_string())
        except ValueError:
            return
        with lock:
            samples.setdefault(str(s.get("node")), []).append(
                (float(s.get("time", time.time())), dict(s.get("outputs") or {}))
            )

    session = _control_session(procs)
    try:
        sub = session.declare_subscriber(keys.status(graph), store)
        time.sleep(seconds)
        sub.undeclare()
    finally:
        session.close()
    return samples


def topics_table(graph: str | None, seconds: float = 2.5) -> str:
    name, procs = one_graph(graph)
    types, subscribers = _links(procs)
    samples = _status_samples(name, procs, seconds)
    rows = []
    for node, series in sorted(samples.items()):
        (t0, first), (t1, last) = series[0], series[-1]
        for port, count in last.items():
            topic = f"{node}/{port}"
            rate = (count - first.get(port, 0)) / (t1 - t0) if t1 > t0 else float("nan")
            subs = ", ".join(subscribers.get(topic, [])) or "-"
            rows.append((topic, types.get(topic, "?"), rate, count, subs))
    if not rows:
        raise InspectError(f"run {name!r}: no telemetry heard within {seconds:g} s")
    head = f"{'topic':<24} {'type':<12} {'rate Hz':>8} {'messages':>9}  subscribers"
    lines = [f"graph {name}: {len(rows)} topics", head]
    for topic, typ, rate, count, subs in rows:
        rate_s = "-" if not np.isfinite(rate) else f"{rate:.1f}"
        lines.append(f"{topic:<24} {typ:<12} {rate_s:>8} {count:>9}  {subs}")
    return "\n".join(lines)


# --- echo and hz -----------------------------------------------------------------------------
def describe_value(value: Any) -> str:
    """A short, one-line description of a message field."""
    if isinstance(value, np.ndarray):
        text = f"array {'x'.join(map(str, value.shape)) or 'scalar'} {value.dtype}"
        if value.size and value.dtype.kind in "iufb":
            finite = value[np.isfinite(value)] if value.dtype.kind == "f" else value
            if finite.size:
                text += f" min {finite.min():.6g} max {finite.max():.6g}"
            text += f" nonzero {int(np.count_nonzero(value))}"
        return text
    if isinstance(value, dict):
        text = json.dumps(value, default=str)
        return text if len(text) <= 120 else text[:117] + "..."
    return repr(value)


def format_message(topic: str, msg: Any, header: dict[str, Any]) -> str:
    meta = header.get("meta") or {}
    lines = [f"--- {topic}: {type(msg).__name__} seq {msg.seq} stamp {msg.stamp:.6f}"]
    if meta.get("lseq") is not None:
        lines[0] += f" (message {meta['lseq']} on this link)"
    for f in dataclasses.fields(msg):
        if f.name not in ("seq", "stamp"):
            lines.append(f"  {f.name}: {describe_value(getattr(msg, f.name))}")
    return "\n".join(lines)


class Tap:
    """A subscription to one topic of the run; messages and end of stream land in a queue."""

    def __init__(self, graph: str, procs: list[dict[str, Any]], node: str, port: str) -> None:
        self.topic = f"{node}/{port}"
        self.session = data_session(procs)
        self.cond = threading.Condition()
        self.items: list[tuple[float, Any, dict[str, Any]]] = []
        self.ended = False
        self.sub = self.session.declare_subscriber(keys.data(graph, node, port), self._on)

    def _on(self, sample: Any) -> None:
        try:
            msg, header = decode(sample.payload.to_bytes())
        except CodecError:
            return
        with self.cond:
            if msg is None:
                self.ended = header.get("control") == "eos" or self.ended
            else:
                self.items.append((time.monotonic(), msg, header))
            self.cond.notify_all()

    def take(self, timeout: float) -> list[tuple[float, Any, dict[str, Any]]]:
        """What arrived, waiting up to `timeout` for something (or the end of stream)."""
        with self.cond:
            if not self.items and not self.ended:
                self.cond.wait(timeout)
            items, self.items = self.items, []
            return items

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def echo(graph: str | None, topic: str, count: int | None, timeout: float) -> int:
    node, port = split_topic(topic)
    name, procs = one_graph(graph)
    tap = Tap(name, procs, node, port)
    shown, deadline = 0, time.monotonic() + timeout
    try:
        while count is None or shown < count:
            items = tap.take(0.5)
            for _, msg, header in items[: None if count is None else count - shown]:
                print(format_message(topic, msg, header), flush=True)
                shown += 1
            if tap.ended and not tap.items:
                print(f"--- {topic}: end of stream", flush=True)
                return 0
            if not shown and time.monotonic() > deadline:
                raise InspectError(
                    f"nothing on {name}/{topic} within {timeout:g} s: is it a topic of the run "
                    "(`rvdslam topics`), and is the run still producing?"
                )
    finally:
        tap.close()
    return 0


def hz_line(times: list[float]) -> str:
    gaps = np.diff(np.array(times))
    if gaps.size == 0:
        return "waiting for two messages"
    return (
        f"average rate: {1 / gaps.mean():.3f} Hz  min: {gaps.min():.4f} s  max: {gaps.max():.4f}"
        f" s  std dev: {gaps.std():.5f} s  window: {gaps.size + 1}"
    )


def hz(graph: str | None, topic: str, window: int, duration: float | None) -> int:
    node, port = split_topic(topic)
    name, procs = one_graph(graph)
    tap = Tap(name, procs, node, port)
    times: list[float] = []
    start = last = time.monotonic()
    try:
        while duration is None or time.monotonic() - start < duration:
            times = (times + [t for t, _, _ in tap.take(0.2)])[-window:]
            if time.monotonic() - last >= 1.0:  # one line a second, as `ros2 topic hz`
                last = time.monotonic()
                print(f"{topic}: {hz_line(times)}", flush=True)
            if tap.ended:
                print(f"{topic}: {hz_line(times)}\n{topic}: end of stream", flush=True)
                break
        else:
            print(f"{topic}: {hz_line(times)}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        tap.close()
    return 0


# --- param and logs --------------------------------------------------------------------------
def param(graph: str | None, op: str, target: str, value: str | None) -> int:
    node, sep, name = target.partition(".")
    if not (sep and node and name):
        raise InspectError(f"{target!r}: give NODE.PARAM, e.g. box.z_max", EXIT_USAGE)
    if (op == "set") != (value is not None):
        raise InspectError("param set needs a VALUE, param get takes none", EXIT_USAGE)
    graph_name, procs = one_graph(graph)
    session = _control_session(procs)
    try:
        payload = live_params.request(op, name, value)
        replies = [
            json.loads(r.ok.payload.to_string())
            for r in session.get(keys.ctl(graph_name, node), payload=payload, timeout=5.0)
            if r.ok is not None
        ]
    finally:
        session.close()
    if not replies:
        raise InspectError(f"no running node {node!r} in run {graph_name!r} answered")
    r = replies[0]
    if not r.get("ok"):
        raise InspectError(f"{node}.{name}: {r.get('error')}", EXIT_USAGE)
    if op == "get":
        print(
            f"{node}.{name} = {json.dumps(r['value'])}"
            + ("" if name in r["live"] else " (not live)")
        )
    else:
        print(
            f"{node}.{name}: {json.dumps(r['old'])} -> {json.dumps(r['value'])} (applied between messages)"
        )
    return 0


def log_file(graph: str | None, node: str, run_dir: Path | None) -> Path:
    from rvdslam.runtime.node_logs import node_log_path

    if run_dir is None:
        _, procs = one_graph(graph)
        run_dir = Path(str(procs[0].get("out_dir")))
    path = node_log_path(run_dir, node)
    if not path.is_file():
        have = sorted(p.stem for p in (run_dir / "logs").glob("*.log"))
        raise InspectError(
            f"{path}: no log of node {node!r}"
            + (f"; logs of: {', '.join(have)}" if have else " (the run folder has no logs/)"),
            EXIT_USAGE,
        )
    return path
