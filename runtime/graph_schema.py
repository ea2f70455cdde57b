"""The graph file's schema as pydantic models; its errors become `GraphIssue`s with file lines.

The models say what may be written where (unknown keys are errors); `graph.py` then checks
what needs the node classes (types, params, ports, wiring, cycles). Each pydantic error is
translated into the message a user can act on, naming node and field, with the line of the
key (`lines`, from `yamlfile.load`) and a "did you mean" where a close name exists.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError
from pydantic_core import ErrorDetails, PydanticCustomError

from rvdslam.runtime.codec import COMPRESSIONS, Compression
from rvdslam.runtime.graph_errors import GraphIssue
from rvdslam.runtime.registry import did_you_mean

MODES = ("lossless", "realtime")
Mode = Literal["lossless", "realtime"]
# node and graph names become key expressions and folder names: a word, at most 64 characters
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]{0,63}")
NAME_RULE = "letters, digits, _ and - (not first), at most 64 characters"
ENDPOINT = re.compile(
    r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.-]*):(\d{1,5})(#\S*)?"
)
ENDPOINT_RULE = "PROTOCOL/HOST:PORT with PROTOCOL tcp, udp, tls or quic, e.g. tcp/192.0.2.10:7447"
Lines = dict[tuple[str, ...], int]


def endpoint_problem(endpoint: object) -> str | None:
    """Why `endpoint` is not a Zenoh endpoint rvdslam accepts, or None if it is one."""
    if not isinstance(endpoint, str):
        return f"expected an endpoint string, got {endpoint!r}"
    m = ENDPOINT.fullmatch(endpoint)
    if m is None:
        return f"malformed endpoint {endpoint!r}"
    if int(m.group(3)) > 65535:
        return f"port {m.group(3)} of {endpoint!r} is over 65535"
    return None


def _endpoints(value: Any) -> Any:
    for endpoint in value if isinstance(value, list) else [value]:
        if problem := endpoint_problem(endpoint):
            raise PydanticCustomError("endpoint", problem)
    return value


def _as_input(value: Any) -> Any:
    return {"from": value} if not isinstance(value, dict) else value


Endpoints = Annotated[str | list[str], BeforeValidator(_endpoints)]
Queue = Annotated[int, Field(strict=True, ge=1)]
# how long a link to another machine may be down before the run fails [s]; 0: not at all
Outage = Annotated[float, Field(ge=0, le=86400)]
OUTAGE_RULE = "seconds a link to another machine may be down, from 0 (not at all) to 86400"
_STRICT = ConfigDict(extra="forbid", strict=True)


class MachineEntry(BaseModel):
    """Where one machine listens for data and for control."""

    model_config = _STRICT
    listen: Endpoints | None = None
    control: Endpoints | None = None


class InputEntry(BaseModel):
    """One input's wiring: `node/port` (or `@telemetry`) and optional flow control."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    source: str = Field(alias="from", strict=True)
    queue: Queue | None = None
    mode: Mode | None = None
    keep_last: Queue | None = None  # a mode of its own: the newest N, the oldest dropped
    outage_s: Outage | None = None


class NodeEntry(BaseModel):
    """One node of the graph, as written (params are checked against the node's class)."""

    model_config = _STRICT
    type: str = Field(min_length=1)
    params: dict[str, Any] = Field(default_factory=dict)
    inputs: dict[str, Annotated[InputEntry, BeforeValidator(_as_input)]] = Field(
        default_factory=dict
    )
    machine: str | None = None
    process: Annotated[str, Field(pattern=r"^[A-Za-z_]\w*$")] | None = None
    compress: str | dict[str, Any] | None = None  # checked by `parse_compression`


class CompressEntry(BaseModel):
    """One output's compression as written: `{codec: jpeg, quality: 80}`, `{codec: png,
    level: 3}`, `{depth_only: true}` (any codec), or just a codec name."""

    model_config = _STRICT
    codec: Literal["none", "png", "jpeg"] = "none"
    quality: Annotated[int, Field(ge=1, le=100)] | None = None
    level: Annotated[int, Field(ge=0, le=9)] | None = None
    depth_only: bool = False


COMPRESS_KEYS = tuple(CompressEntry.model_fields)


def parse_compression(raw: Any) -> Compression | str:
    """One output's `compress:` value as a `Compression`, or what is wrong with it."""
    entry = {"codec": raw} if isinstance(raw, str) else raw
    if not isinstance(entry, dict):
        return f"expected a codec name or {{codec: ..., quality: ...}}, got {raw!r}"
    try:
        c = CompressEntry.model_validate(entry)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            return f"unknown compression key {key!r} (valid keys: {', '.join(COMPRESS_KEYS)})"
        if key == "codec":
            return f"unknown compression {entry['codec']!r} (use one of {', '.join(COMPRESSIONS)})"
        return f"{key}: {err['msg'].lower()}, got {err.get('input')!r}"
    if c.quality is not None and c.codec != "jpeg":
        return f"quality is for codec: jpeg, not {c.codec} (PNG takes level: 0-9)"
    level = 1 if c.level is None else c.level
    return Compression(c.codec, c.quality or 90, level, c.depth_only)


class GraphFile(BaseModel):
    """The top level of a graph file; `nodes` entries are validated one by one (`NodeEntry`)."""

    model_config = _STRICT
    name: str | None = None
    description: str | None = None
    mode: Mode = "lossless"
    queue: Queue | None = None  # None: per mode (lossless 4, realtime 1 = newest only)
    outage_s: Outage = 0.0  # the default of every link's `outage_s`
    # links between processes of one host carry large messages in shared memory (runtime.shm)
    shared_memory: bool = True
    machines: dict[str, MachineEntry] = Field(default_factory=dict)
    plugins: list[str] = Field(default_factory=list)
    nodes: dict[Any, Any]  # names are checked with the entries, so a bad one is named


def _none_is_empty(raw: dict[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    """`params:` with nothing after it means no params, as in the YAML the README shows."""
    return {k: v for k, v in raw.items() if not (k in keys and v is None)}


def parse_graph(raw: dict[str, Any], lines: Lines) -> tuple[GraphFile | None, list[GraphIssue]]:
    """The top level of a graph file, or None and the issues found."""
    try:
        return GraphFile.model_validate(_none_is_empty(raw, ("machines", "plugins"))), []
    except ValidationError as exc:
        return None, [_graph_issue(e, lines) for e in exc.errors()]


def parse_node(name: str, raw: Any, lines: Lines) -> tuple[NodeEntry | None, list[GraphIssue]]:
    """One node entry, or None and the issues found."""
    path = ("nodes", name)
    if not isinstance(raw, dict):
        return None, [_issue("a node must be a mapping with at least `type:`", lines, path, name)]
    try:
        return NodeEntry.model_validate(_none_is_empty(raw, ("params", "inputs"))), []
    except ValidationError as exc:
        return None, [_node_issue(name, e, lines) for e in exc.errors()]


def _issue(
    message: str,
    lines: Lines,
    path: Sequence[Any],
    node: str | None = None,
    fld: str | None = None,
    hint: str | None = None,
) -> GraphIssue:
    """An issue placed on the line of the deepest key of `path` the file has."""
    keys = tuple(str(p) for p in path)
    line = next((lines[keys[:n]] for n in range(len(keys), 0, -1) if keys[:n] in lines), None)
    return GraphIssue(message, node, fld, line, hint)


def _unknown(key: str, valid: Sequence[str]) -> str | None:
    return did_you_mean(key, valid, f"valid keys: {', '.join(valid)}")


def _graph_issue(err: ErrorDetails, lines: Lines) -> GraphIssue:
    loc, kind, value = err["loc"], err["type"], err.get("input")
    top = str(loc[0]) if loc else ""
    if kind == "extra_forbidden" and len(loc) == 1:
        hint = _unknown(top, list(GraphFile.model_fields))
        return _issue(f"unknown top-level key {top!r}", lines, loc, hint=hint)
    if top == "nodes":
        hint = "add a `nodes:` mapping of name -> {type: ...}"
        return _issue("the graph has no nodes", lines, loc, fld="nodes", hint=hint)
    if top == "mode":
        hint = f"use one of {', '.join(MODES)}"
        return _issue(f"unknown mode {value!r}", lines, loc, fld="mode", hint=hint)
    if top == "queue":
        return _issue(f"queue must be a whole number >= 1, got {value!r}", lines, loc, fld=top)
    if top == "outage_s":
        return _issue(f"bad outage_s {value!r}", lines, loc, fld=top, hint=OUTAGE_RULE)
    if top == "machines":
        return _machine_issue(err, lines)
    if top == "plugins":
        hint = "a list of folders, relative to the graph file"
        message = f"plugins must be a list of folders, got {value!r}"
        return _issue(message, lines, loc, fld=top, hint=hint)
    if top == "name":
        return _issue(f"graph name {value!r} is not allowed", lines, loc, fld=top, hint=NAME_RULE)
    return _issue(f"{err['msg']} (got {value!r})", lines, loc, fld=top)


def _machine_issue(err: ErrorDetails, lines: Lines) -> GraphIssue:
    loc, kind = err["loc"], err["type"]
    if len(loc) == 1:
        return _issue(
            "machines must map a machine name to its endpoints", lines, loc, fld="machines"
        )
    fld = ".".join(str(p) for p in loc[:3])
    if len(loc) == 2:
        message = "a machine must be a mapping {listen: ..., control: ...}"
        return _issue(message, lines, loc, fld=fld)
    if kind == "extra_forbidden":
        hint = _unknown(str(loc[2]), list(MachineEntry.model_fields))
        return _issue(f"unknown machine key {loc[2]!r}", lines, loc, fld=fld, hint=hint)
    message = err["msg"] if kind == "endpoint" else f"{err['msg']} (got {err.get('input')!r})"
    return _issue(message, lines, loc, fld=fld, hint=ENDPOINT_RULE)


def _node_issue(name: str, err: ErrorDetails, lines: Lines) -> GraphIssue:
    loc, kind, value = err["loc"], err["type"], err.get("input")
    path, key = ("nodes", name, *loc), str(loc[0]) if loc else ""
    if kind == "extra_forbidden" and len(loc) == 1:
        hint = _unknown(key, list(NodeEntry.model_fields))
        return _issue(f"unknown key {key!r}", lines, path, name, key, hint)
    if key == "type":
        hint = "run `rvdslam nodes` for the node types"
        return _issue("missing `type:`", lines, path[:2], name, key, hint)
    if key == "inputs":
        return _input_issue(name, err, lines)
    messages = {
        "params": "params must be a mapping of name: value",
        "machine": f"machine must be a name, got {value!r}",
        "process": f"process must be a simple name, got {value!r}",
        "compress": "compress must be a codec name, {codec: ..., quality: ...} or a mapping "
        "port: codec",
    }
    return _issue(messages.get(key, err["msg"]), lines, path, name, key)


def _input_issue(name: str, err: ErrorDetails, lines: Lines) -> GraphIssue:
    loc, kind, value = err["loc"], err["type"], err.get("input")
    path = ("nodes", name, *loc[:2])
    if len(loc) == 1:
        return _issue("inputs must map an input port to node/port", lines, path, name, "inputs")
    fld, key = f"inputs.{loc[1]}", str(loc[2]) if len(loc) > 2 else ""
    if kind == "extra_forbidden":
        hint = f"valid keys: {', '.join(InputEntry.model_fields)}".replace("source", "from")
        return _issue(f"unknown input key {key!r}", lines, path, name, fld, hint)
    if key in ("queue", "keep_last"):
        message = f"{key} must be a whole number >= 1, got {value!r}"
        return _issue(message, lines, path, name, f"{fld}.{key}")
    if key == "mode":
        hint = f"use one of {', '.join(MODES)}"
        return _issue(f"unknown mode {value!r}", lines, path, name, f"{fld}.mode", hint)
    if key == "outage_s":
        message = f"bad outage_s {value!r}"
        return _issue(message, lines, path, name, f"{fld}.outage_s", OUTAGE_RULE)
    hint = "for example `camera/frames`"
    return _issue(f"expected NODE/PORT, got {value!r}", lines, path, name, fld, hint)
