"""Graph files: load YAML, apply `--set` overrides, validate everything before anything runs.

A graph is a dict of named nodes, each with a `type`, `params`, `inputs` wired as
``port: node/port`` (or ``{from: node/port, queue: N, mode: realtime}``), and optional
`machine`, `process` and `compress`. Every problem found becomes a `GraphIssue` naming the
file, node, field and (where YAML gives it) the line, with a suggestion; all of them are
reported together and nothing starts.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from rvdslam.runtime import yamlfile
from rvdslam.runtime.codec import COMPRESSIONS
from rvdslam.runtime.messages import Status, is_compatible
from rvdslam.runtime.node import Node, Params, Source
from rvdslam.runtime.registry import UnknownNodeType, resolve, suggest

MODES = ("lossless", "realtime")
GRAPH_KEYS = ("name", "description", "mode", "queue", "machines", "plugins", "nodes")
MACHINE_KEYS = ("listen", "control")
NODE_KEYS = ("type", "params", "inputs", "machine", "process", "compress")
INPUT_KEYS = ("from", "queue", "mode")
TELEMETRY = "@telemetry"  # an input wired here receives every node's Status, about once a second
DEFAULT_QUEUE = 4  # lossless; a realtime input keeps only the newest message
# node and graph names become key expressions and folder names: a word, at most 64 characters
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]{0,63}")
NAME_RULE = "letters, digits, _ and - (not first), at most 64 characters"
ENDPOINT = re.compile(
    r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.-]*):(\d{1,5})(#[^\s]*)?"
)
ENDPOINT_RULE = "PROTOCOL/HOST:PORT with PROTOCOL tcp, udp, tls or quic, e.g. tcp/192.0.2.10:7447"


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


@dataclass
class GraphIssue:
    """One problem in a graph file."""

    message: str
    node: str | None = None
    field: str | None = None
    line: int | None = None
    hint: str | None = None

    def format(self, file: str) -> str:
        where = file + (f":{self.line}" if self.line else "")
        what = ".".join(p for p in (self.node, self.field) if p)
        text = f"{where}: " + (f"{what}: " if what else "") + self.message
        return text + (f" ({self.hint})" if self.hint else "")


class GraphError(Exception):
    """A graph that must not run; `issues` says why, each naming file, node and field."""

    def __init__(self, file: str, issues: list[GraphIssue]) -> None:
        self.file, self.issues = file, issues
        super().__init__("\n".join(i.format(file) for i in issues))


@dataclass
class InputSpec:
    source_node: str
    source_port: str
    queue: int
    mode: str


@dataclass
class NodeSpec:
    name: str
    type: str
    cls: type[Node]
    params: Params
    inputs: dict[str, InputSpec] = field(default_factory=dict)
    machine: str | None = None
    process: str | None = None
    compress: dict[str, str] = field(default_factory=dict)

    def build(self, context: Any = None) -> Node:
        return self.cls(self.params, context=context)


@dataclass
class Graph:
    """A validated graph, ready to run."""

    name: str
    mode: str
    nodes: dict[str, NodeSpec]
    machines: dict[str, dict[str, Any]]
    file: str = "<graph>"
    notes: list[str] = field(default_factory=list)
    plugin_dirs: list[Path] = field(
        default_factory=list
    )  # where `module:Class` types may come from

    def to_dict(self) -> dict[str, Any]:
        """The resolved graph (every param explicit), as saved in the run folder."""
        nodes = {}
        for n in self.nodes.values():
            entry: dict[str, Any] = {"type": n.type, "params": n.params.model_dump(mode="json")}
            if n.inputs:
                entry["inputs"] = {
                    p: {
                        "from": i.source_node
                        if i.source_node == TELEMETRY
                        else f"{i.source_node}/{i.source_port}",
                        "queue": i.queue,
                        "mode": i.mode,
                    }
                    for p, i in n.inputs.items()
                }
            for key in ("machine", "process"):
                if getattr(n, key):
                    entry[key] = getattr(n, key)
            if n.compress:
                entry["compress"] = n.compress
            nodes[n.name] = entry
        out: dict[str, Any] = {"name": self.name, "mode": self.mode, "nodes": nodes}
        if self.machines:
            out["machines"] = self.machines
        if self.plugin_dirs:  # absolute: a `process:` worker reads this copy from the run folder
            out["plugins"] = [str(d) for d in self.plugin_dirs]
        return out

    def consumers(self, node: str, port: str) -> list[tuple[str, str]]:
        """The (node, input) pairs fed by one output."""
        return [
            (n.name, p)
            for n in self.nodes.values()
            for p, i in n.inputs.items()
            if (i.source_node, i.source_port) == (node, port)
        ]

    def machine_names(self) -> list[str]:
        names = set(self.machines) | {n.machine for n in self.nodes.values() if n.machine}
        return sorted(names)


def parse_override(item: str) -> tuple[str, str, Any]:
    """`node.field=value` (value parsed as YAML) -> (node, field, value)."""
    target, eq, raw = item.partition("=")
    node, dot, key = target.strip().partition(".")
    if not eq or not dot or not node or not key:
        raise ValueError(f"--set {item!r}: expected NODE.PARAM=VALUE or NODE.type=TYPE")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return node, key.strip(), value


def _read(file: str) -> str:
    """The graph file's text; its size is checked before a byte is read."""
    try:
        size = Path(file).stat().st_size
        if size > yamlfile.MAX_BYTES:
            raise GraphError(
                file,
                [
                    GraphIssue(
                        f"refused: file is {size:,} bytes; the limit is {yamlfile.MAX_BYTES:,}"
                    )
                ],
            )
        return Path(file).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not a UTF-8 text file"
        raise GraphError(file, [GraphIssue(f"cannot read graph file: {why}")]) from exc


def load_graph(
    path: str | Path | None = None,
    *,
    text: str | None = None,
    overrides: list[str] = (),
    mode: str | None = None,
    machine: str | None = None,
) -> Graph:
    """Read, override and validate a graph; raises GraphError listing every problem."""
    file = str(path) if path is not None else "<graph>"
    if text is None:
        text = _read(file)
    try:
        raw, lines, duplicates = yamlfile.load(text)
    except yamlfile.YamlLimitError as exc:
        raise GraphError(file, [GraphIssue(f"refused: {exc}", line=exc.line)]) from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise GraphError(
            file,
            [
                GraphIssue(
                    f"YAML syntax error: {problem}",
                    line=mark.line + 1 if mark else None,
                    hint=f"column {mark.column + 1}" if mark else None,
                )
            ],
        ) from exc
    default_name = Path(file).stem if path is not None else "graph"
    return validate(
        raw,
        file=file,
        lines=lines,
        duplicates=duplicates,
        overrides=overrides,
        mode=mode,
        machine=machine,
        default_name=default_name,
        folder=Path(file).resolve().parent if path is not None else None,
    )


def validate(
    raw: Any,
    *,
    file: str = "<graph>",
    lines: dict[tuple[str, ...], int] | None = None,
    duplicates: list[tuple[tuple[str, ...], int]] = (),
    overrides: list[str] = (),
    mode: str | None = None,
    machine: str | None = None,
    default_name: str = "graph",
    folder: Path | None = None,
) -> Graph:
    """Validate a graph given as plain data (see `load_graph`); `folder` holds its plug-ins."""
    return _Validator(file, lines or {}, list(duplicates), folder).run(
        raw, list(overrides), mode, machine, default_name
    )


class _Validator:
    def __init__(
        self,
        file: str,
        lines: dict[tuple[str, ...], int],
        duplicates: list,
        folder: Path | None,
    ) -> None:
        self.file, self.lines, self.issues = file, lines, []
        self.notes: list[str] = []
        self.folder = folder
        self.plugin_dirs: list[Path] = [folder] if folder else []
        for path, line in duplicates:
            what = "node" if len(path) == 2 and path[0] == "nodes" else "key"
            self.add(
                f"duplicate {what} name {path[-1]!r}",
                node=path[1] if len(path) > 1 else None,
                line=line,
                hint="each name must be unique; rename one of them",
            )

    def add(
        self,
        message: str,
        node: str | None = None,
        fld: str | None = None,
        line: int | None = None,
        hint: str | None = None,
        path: tuple[str, ...] = (),
    ) -> None:
        if line is None and path:
            line = self.line(*path)
        self.issues.append(GraphIssue(message, node, fld, line, hint))

    def line(self, *path: str) -> int | None:
        for n in range(len(path), 0, -1):
            if path[:n] in self.lines:
                return self.lines[path[:n]]
        return None

    def fail_if_any(self) -> None:
        if self.issues:
            raise GraphError(self.file, self.issues)

    # ----------------------------------------------------------------------------------
    def run(
        self,
        raw: Any,
        overrides: list[str],
        mode: str | None,
        machine: str | None,
        default_name: str,
    ) -> Graph:
        if not isinstance(raw, dict):
            self.add(
                "a graph file must be a mapping with a `nodes:` section",
                hint="see graphs/default.yaml",
            )
            self.fail_if_any()
        raw = copy.deepcopy(raw)
        if "grid" in raw and "nodes" not in raw:
            self.add(
                "this is a sweep file, not a graph", hint=f"run it with `rvdslam sweep {self.file}`"
            )
            self.fail_if_any()
        for key in raw:
            if key not in GRAPH_KEYS:
                close = suggest(str(key), GRAPH_KEYS)
                self.add(
                    f"unknown top-level key {key!r}",
                    path=(str(key),),
                    hint=f"did you mean {close!r}?"
                    if close
                    else f"valid keys: {', '.join(GRAPH_KEYS)}",
                )
        nodes_raw = raw.get("nodes")
        if not isinstance(nodes_raw, dict) or not nodes_raw:
            self.add(
                "the graph has no nodes",
                fld="nodes",
                path=("nodes",),
                hint="add a `nodes:` mapping of name -> {type: ...}",
            )
            self.fail_if_any()
        type_overridden = self._apply_overrides(nodes_raw, overrides)
        graph_mode = mode or raw.get("mode", "lossless")
        if graph_mode not in MODES:
            self.add(
                f"unknown mode {graph_mode!r}",
                fld="mode",
                path=("mode",),
                hint=f"use one of {', '.join(MODES)}",
            )
        queue = raw.get("queue")  # None: per mode (lossless 4, realtime 1 = newest only)
        if queue is not None and (
            not isinstance(queue, int) or isinstance(queue, bool) or queue < 1
        ):
            self.add(
                f"queue must be a whole number >= 1, got {queue!r}", fld="queue", path=("queue",)
            )
            queue = None
        machines = self._machines(raw.get("machines") or {})
        self._plugins(raw.get("plugins") or [])
        specs: dict[str, NodeSpec] = {}
        for name, entry in nodes_raw.items():
            spec = self._node(str(name), entry, machines, name in type_overridden)
            if spec is not None:
                specs[spec.name] = spec
        name = raw.get("name", default_name)
        if not isinstance(name, str) or not NAME.fullmatch(name):
            self.add(
                f"graph name {name!r} is not allowed",
                fld="name",
                path=("name",),
                hint=f"it names the run folder: use {NAME_RULE}",
            )
        self.fail_if_any()
        self._wire(specs, graph_mode if graph_mode in MODES else "lossless", queue)
        self._check_cycles(specs)
        graph = Graph(name, graph_mode, specs, machines, self.file, self.notes, self.plugin_dirs)
        if machine is not None and machine not in graph.machine_names():
            known = graph.machine_names()
            close = suggest(machine, known)
            self.add(
                f"unknown machine {machine!r} given on the command line",
                hint=(f"did you mean {close!r}? " if close else "")
                + (
                    f"machines in this graph: {', '.join(known)}"
                    if known
                    else "no node of this graph has a `machine:`"
                ),
            )
        self.fail_if_any()
        return graph

    def _machines(self, raw: Any) -> dict[str, dict[str, Any]]:
        """`machines:` as name -> {listen, control}, every endpoint checked."""
        if not isinstance(raw, dict):
            self.add(
                "machines must map a machine name to its endpoints",
                fld="machines",
                path=("machines",),
            )
            return {}
        for name, entry in raw.items():
            path = ("machines", str(name))
            if not isinstance(entry, dict):
                self.add("a machine must be a mapping {listen: ..., control: ...}", path=path)
                continue
            for key, value in entry.items():
                if key not in MACHINE_KEYS:
                    self.add(
                        f"unknown machine key {key!r}",
                        fld=f"machines.{name}",
                        path=(*path, str(key)),
                        hint=f"valid keys: {', '.join(MACHINE_KEYS)}",
                    )
                    continue
                for endpoint in value if isinstance(value, list) else [value]:
                    if problem := endpoint_problem(endpoint):
                        self.add(
                            problem,
                            fld=f"machines.{name}.{key}",
                            path=(*path, str(key)),
                            hint=ENDPOINT_RULE,
                        )
        return raw

    def _plugins(self, raw: Any) -> None:
        """`plugins:` folders (relative to the graph's folder) that `module:Class` types use."""
        if not isinstance(raw, list):
            raw = [raw]
        for entry in raw:
            folder = Path(str(entry)).expanduser()
            if not folder.is_absolute():
                folder = (self.folder or Path.cwd()) / folder
            if not isinstance(entry, str) or not folder.is_dir():
                self.add(
                    f"plug-in folder {entry!r} not found",
                    fld="plugins",
                    path=("plugins",),
                    hint="a list of folders, relative to the graph file",
                )
            elif folder.resolve() not in self.plugin_dirs:
                self.plugin_dirs.append(folder.resolve())

    def _apply_overrides(self, nodes_raw: dict, overrides: list[str]) -> set[str]:
        type_overridden: set[str] = set()
        for item in overrides:
            try:
                node, key, value = parse_override(item)
            except ValueError as exc:
                self.add(str(exc))
                continue
            if node not in nodes_raw:
                close = suggest(node, [str(n) for n in nodes_raw])
                self.add(
                    f"--set {item!r}: no node named {node!r}",
                    hint=f"did you mean {close!r}?" if close else None,
                )
                continue
            entry = nodes_raw[node]
            if not isinstance(entry, dict):
                continue
            if not isinstance(entry.get("params") or {}, dict) or not isinstance(
                entry.get("inputs") or {}, dict
            ):
                continue  # reported with the node below
            if key in ("type", "machine", "process"):
                entry[key] = value
                if key == "type":
                    type_overridden.add(node)
            elif key.startswith("inputs."):
                entry["inputs"] = entry.get("inputs") or {}
                entry["inputs"][key.split(".", 1)[1]] = value
            else:
                params = entry.setdefault("params", {}) or {}
                entry["params"] = params
                params[key] = value
                entry.setdefault("_set", set()).add(key)
        return type_overridden

    def _node(
        self, name: str, entry: Any, machines: dict, type_overridden: bool
    ) -> NodeSpec | None:
        path = ("nodes", name)
        if not NAME.fullmatch(name):
            self.add(
                f"node name {name!r} is not allowed",
                node=name,
                path=path,
                hint=f"it names keys and files: use {NAME_RULE}",
            )
            return None
        if not isinstance(entry, dict):
            self.add("a node must be a mapping with at least `type:`", node=name, path=path)
            return None
        set_by_cli = entry.pop("_set", set())
        for key in entry:
            if key not in NODE_KEYS:
                close = suggest(str(key), NODE_KEYS)
                self.add(
                    f"unknown key {key!r}",
                    node=name,
                    fld=str(key),
                    path=(*path, str(key)),
                    hint=f"did you mean {close!r}?"
                    if close
                    else f"valid keys: {', '.join(NODE_KEYS)}",
                )
        type_name = entry.get("type")
        if not isinstance(type_name, str) or not type_name:
            self.add(
                "missing `type:`",
                node=name,
                fld="type",
                path=path,
                hint="run `rvdslam nodes` for the node types",
            )
            return None
        try:
            cls = resolve(type_name, self.plugin_dirs)
        except UnknownNodeType as exc:
            self.add(str(exc), node=name, fld="type", path=(*path, "type"), hint=exc.hint)
            return None
        params_raw = entry.get("params") or {}
        if not isinstance(params_raw, dict):
            self.add(
                "params must be a mapping of name: value",
                node=name,
                fld="params",
                path=(*path, "params"),
            )
            return None
        fields = cls.Params.model_fields
        if type_overridden:
            dropped = [k for k in params_raw if k not in fields and k not in set_by_cli]
            for k in dropped:
                params_raw.pop(k)
            if dropped:
                self.notes.append(
                    f"{name}: type set to {type_name!r}; dropped params it does not "
                    f"take: {', '.join(dropped)}"
                )
        params = self._params(name, cls, params_raw, path)
        machine = entry.get("machine")
        if machine is not None and not isinstance(machine, str):
            self.add(
                f"machine must be a name, got {machine!r}",
                node=name,
                fld="machine",
                path=(*path, "machine"),
            )
        elif machine and machines and machine not in machines:
            close = suggest(machine, list(machines))
            self.add(
                f"machine {machine!r} is not in the graph's `machines:`",
                node=name,
                fld="machine",
                path=(*path, "machine"),
                hint=f"did you mean {close!r}?" if close else f"known: {', '.join(machines)}",
            )
        process = entry.get("process")
        if process is not None and (not isinstance(process, str) or not process.isidentifier()):
            self.add(
                f"process must be a simple name, got {process!r}",
                node=name,
                fld="process",
                path=(*path, "process"),
            )
        compress = self._compress(name, cls, entry.get("compress"), path)
        spec = NodeSpec(name, type_name, cls, params, {}, machine, process, compress)  # type: ignore[arg-type]
        spec._raw_inputs = entry.get("inputs") or {}  # type: ignore[attr-defined]
        return spec if params is not None else None

    def _params(
        self, name: str, cls: type[Node], raw: dict, path: tuple[str, ...]
    ) -> Params | None:
        try:
            return cls.Params(**raw)
        except ValidationError as exc:
            fields = list(cls.Params.model_fields)
            for err in exc.errors():
                key = ".".join(str(x) for x in err["loc"]) or "params"
                top = str(err["loc"][0]) if err["loc"] else ""
                if err["type"] == "extra_forbidden":
                    close = suggest(top, fields)
                    self.add(
                        f"unknown param {top!r} for node type {cls.__name__}",
                        node=name,
                        fld=f"params.{key}",
                        path=(*path, "params", top),
                        hint=f"did you mean {close!r}?"
                        if close
                        else (f"it takes: {', '.join(fields)}" if fields else "it takes no params"),
                    )
                else:
                    value = raw.get(top)
                    self.add(
                        f"{err['msg']} (got {value!r})",
                        node=name,
                        fld=f"params.{key}",
                        path=(*path, "params", top),
                        hint=_param_hint(cls, top),
                    )
            return None
        except TypeError as exc:
            self.add(f"bad params: {exc}", node=name, fld="params", path=(*path, "params"))
            return None

    def _compress(
        self, name: str, cls: type[Node], raw: Any, path: tuple[str, ...]
    ) -> dict[str, str]:
        if raw is None:
            return {}
        if isinstance(raw, str):
            raw = {port: raw for port in cls.outputs}
        if not isinstance(raw, dict):
            self.add(
                "compress must be a codec name or a mapping port: codec",
                node=name,
                fld="compress",
                path=(*path, "compress"),
            )
            return {}
        out = {}
        for port, codec in raw.items():
            if port not in cls.outputs:
                self.add(
                    f"compress names unknown output {port!r}",
                    node=name,
                    fld="compress",
                    path=(*path, "compress"),
                    hint=f"outputs: {', '.join(cls.outputs)}",
                )
            elif codec not in COMPRESSIONS:
                self.add(
                    f"unknown compression {codec!r}",
                    node=name,
                    fld=f"compress.{port}",
                    path=(*path, "compress"),
                    hint=f"use one of {', '.join(COMPRESSIONS)}",
                )
            else:
                out[port] = codec
        return out

    def _wire(self, specs: dict[str, NodeSpec], mode: str, queue: int | None) -> None:
        for spec in specs.values():
            raw_inputs = spec._raw_inputs  # type: ignore[attr-defined]
            path = ("nodes", spec.name, "inputs")
            if not isinstance(raw_inputs, dict):
                self.add(
                    "inputs must map an input port to node/port",
                    node=spec.name,
                    fld="inputs",
                    path=path,
                )
                continue
            if issubclass(spec.cls, Source) and raw_inputs:
                self.add(
                    f"{spec.type} is a source and takes no inputs",
                    node=spec.name,
                    fld="inputs",
                    path=path,
                )
                continue
            for port, wiring in raw_inputs.items():
                self._input(spec, specs, str(port), wiring, mode, queue, (*path, str(port)))
            for port in spec.cls.required():
                if port not in raw_inputs:
                    self.add(
                        f"required input {port!r} is not connected",
                        node=spec.name,
                        fld=f"inputs.{port}",
                        path=path if path in self.lines else ("nodes", spec.name),
                        hint=f"add `inputs: {{{port}: NODE/PORT}}` carrying "
                        f"{spec.cls.inputs[port].__name__}",
                    )
        self.fail_if_any()

    def _input(
        self,
        spec: NodeSpec,
        specs: dict[str, NodeSpec],
        port: str,
        wiring: Any,
        mode: str,
        queue: int | None,
        path: tuple[str, ...],
    ) -> None:
        node, fld = spec.name, f"inputs.{port}"
        if port not in spec.cls.inputs:
            close = suggest(port, list(spec.cls.inputs))
            self.add(
                f"{spec.type} has no input {port!r}",
                node=node,
                fld=fld,
                path=path,
                hint=f"did you mean {close!r}?"
                if close
                else f"inputs: {', '.join(spec.cls.inputs) or 'none'}",
            )
            return
        in_queue, in_mode = queue, mode
        if isinstance(wiring, dict):
            for key in wiring:
                if key not in INPUT_KEYS:
                    self.add(
                        f"unknown input key {key!r}",
                        node=node,
                        fld=fld,
                        path=path,
                        hint=f"valid keys: {', '.join(INPUT_KEYS)}",
                    )
            in_queue = wiring.get("queue", queue)
            in_mode = wiring.get("mode", mode)
            wiring = wiring.get("from")
        if in_queue is None:
            in_queue = DEFAULT_QUEUE if in_mode == "lossless" else 1
        if not isinstance(in_queue, int) or isinstance(in_queue, bool) or in_queue < 1:
            self.add(
                f"queue must be a whole number >= 1, got {in_queue!r}",
                node=node,
                fld=f"{fld}.queue",
                path=path,
            )
            return
        if in_mode not in MODES:
            self.add(
                f"unknown mode {in_mode!r}",
                node=node,
                fld=f"{fld}.mode",
                path=path,
                hint=f"use one of {', '.join(MODES)}",
            )
            return
        if wiring == TELEMETRY:
            if not issubclass(Status, spec.cls.inputs[port]):
                self.add(
                    f"{TELEMETRY} carries Status but {port!r} takes "
                    f"{spec.cls.inputs[port].__name__}",
                    node=node,
                    fld=fld,
                    path=path,
                )
                return
            spec.inputs[port] = InputSpec(TELEMETRY, "", in_queue, "realtime")
            return
        if not isinstance(wiring, str) or wiring.count("/") != 1:
            self.add(
                f"expected NODE/PORT, got {wiring!r}",
                node=node,
                fld=fld,
                path=path,
                hint="for example `camera/frames`",
            )
            return
        src_name, src_port = wiring.split("/")
        src = specs.get(src_name)
        if src is None:
            close = suggest(src_name, list(specs))
            self.add(
                f"wired to missing node {src_name!r}",
                node=node,
                fld=fld,
                path=path,
                hint=f"did you mean {close!r}?" if close else f"nodes: {', '.join(specs)}",
            )
            return
        if src_port not in src.cls.outputs:
            close = suggest(src_port, list(src.cls.outputs))
            self.add(
                f"node {src_name!r} ({src.type}) has no output {src_port!r}",
                node=node,
                fld=fld,
                path=path,
                hint=f"did you mean {close!r}?"
                if close
                else f"outputs: {', '.join(src.cls.outputs) or 'none'}",
            )
            return
        produced, consumed = src.cls.outputs[src_port], spec.cls.inputs[port]
        if not is_compatible(produced, consumed):
            self.add(
                f"port type mismatch: {src_name}/{src_port} carries {produced.__name__} "
                f"but {port!r} takes {consumed.__name__}",
                node=node,
                fld=fld,
                path=path,
                hint=_producers_hint(specs, consumed),
            )
            return
        spec.inputs[port] = InputSpec(src_name, src_port, in_queue, in_mode)

    def _check_cycles(self, specs: dict[str, NodeSpec]) -> None:
        state: dict[str, int] = {}
        stack: list[str] = []

        def visit(name: str) -> list[str] | None:
            state[name] = 1
            stack.append(name)
            for i in specs[name].inputs.values():
                if i.source_node == TELEMETRY:
                    continue
                if state.get(i.source_node) == 1:
                    return stack[stack.index(i.source_node) :] + [i.source_node]
                if i.source_node not in state and (cycle := visit(i.source_node)):
                    return cycle
            stack.pop()
            state[name] = 2
            return None

        for name in specs:
            if name not in state and (cycle := visit(name)):
                self.add(
                    "cycle: " + " <- ".join(cycle),
                    node=cycle[0],
                    fld="inputs",
                    path=("nodes", cycle[0], "inputs"),
                    hint="data must flow one way; remove one of these links",
                )
                return


def _param_hint(cls: type[Node], key: str) -> str | None:
    f = cls.Params.model_fields.get(key)
    if f is None:
        return None
    bits = [f"default {f.default!r}"]
    for m in f.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            if getattr(m, attr, None) is not None:
                bits.append(f"{sym} {getattr(m, attr)}")
    if f.description:
        bits.append(f.description)
    return "; ".join(bits)


def _producers_hint(specs: dict[str, NodeSpec], consumed: type) -> str | None:
    ok = [
        f"{s.name}/{p}"
        for s in specs.values()
        for p, t in s.cls.outputs.items()
        if is_compatible(t, consumed)
    ]
    return f"outputs carrying {consumed.__name__}: {', '.join(ok)}" if ok else None
