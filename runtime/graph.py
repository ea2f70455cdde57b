"""Graph files: load YAML, apply `--set` overrides, validate everything before anything runs.

A graph is a dict of named nodes, each with a `type`, `params`, `inputs` wired as
``port: node/port`` (or ``{from: node/port, queue: N, mode: realtime, outage_s: S}``, or
``keep_last: N`` instead of queue and mode), and optional
`machine`, `process` and `compress`. `graph_schema` checks what is written where; this module
checks what needs the node classes: types, params, ports, port types, machines, cycles. Every
problem found becomes a `GraphIssue` naming the file, node, field and line, with a
suggestion; all of them are reported together and nothing starts.
"""

from __future__ import annotations

import builtins
import copy
import graphlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from rvdslam.runtime import yamlfile
from rvdslam.runtime.codec import Compression
from rvdslam.runtime.graph_errors import GraphError, GraphIssue
from rvdslam.runtime.graph_schema import (
    COMPRESS_KEYS,
    MODES,
    NAME,
    NAME_RULE,
    GraphFile,
    InputEntry,
    Lines,
    MachineEntry,
    NodeEntry,
    parse_compression,
    parse_graph,
    parse_node,
)
from rvdslam.runtime.messages import Status, is_compatible
from rvdslam.runtime.node import Node, Params, Source
from rvdslam.runtime.nodeinfo import param_hint
from rvdslam.runtime.registry import UnknownNodeType, did_you_mean, resolve, suggest

__all__ = ["MODES", "TELEMETRY", "Graph", "GraphError", "GraphIssue", "load_graph", "validate"]
TELEMETRY = "@telemetry"  # an input wired here receives every node's Status, about once a second
DEFAULT_QUEUE = 4  # lossless; a realtime input keeps only the newest message
KEEP_LAST = "keep_last"  # an input's mode when it says `keep_last: N`


@dataclass
class InputSpec:
    source_node: str
    source_port: str
    queue: int
    mode: str
    outage_s: float = 0.0  # how long the link may be down when it crosses machines


@dataclass
class NodeSpec:
    name: str
    type: str
    cls: builtins.type[Node]  # `type` is the field above inside this class
    params: Params
    inputs: dict[str, InputSpec] = field(default_factory=dict)
    machine: str | None = None
    process: str | None = None
    compress: dict[str, Compression] = field(default_factory=dict)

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
    outage_s: float = 0.0  # links' default, and for nodes of another machine with no link
    shared_memory: bool = True  # between processes of one host (runtime.shm); False: bytes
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
                        **(
                            {"keep_last": i.queue}
                            if i.mode == KEEP_LAST
                            else {"queue": i.queue, "mode": i.mode}
                        ),
                        **({"outage_s": i.outage_s} if i.outage_s else {}),
                    }
                    for p, i in n.inputs.items()
                }
            for key in ("machine", "process"):
                if getattr(n, key):
                    entry[key] = getattr(n, key)
            if n.compress:
                entry["compress"] = {p: c.to_dict() for p, c in n.compress.items()}
            nodes[n.name] = entry
        out: dict[str, Any] = {"name": self.name, "mode": self.mode, "nodes": nodes}
        if self.outage_s:
            out["outage_s"] = self.outage_s
        if not self.shared_memory:
            out["shared_memory"] = False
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
            message = f"refused: file is {size:,} bytes; the limit is {yamlfile.MAX_BYTES:,}"
            raise GraphError(file, [GraphIssue(message)])
        return Path(file).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not a UTF-8 text file"
        raise GraphError(file, [GraphIssue(f"cannot read graph file: {why}")]) from exc


def load_graph(
    path: str | Path | None = None,
    *,
    text: str | None = None,
    overrides: Sequence[str] = (),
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
        issue = GraphIssue(
            f"YAML syntax error: {problem}",
            line=mark.line + 1 if mark else None,
            hint=f"column {mark.column + 1}" if mark else None,
        )
        raise GraphError(file, [issue]) from exc
    return validate(
        raw,
        file=file,
        lines=lines,
        duplicates=duplicates,
        overrides=overrides,
        mode=mode,
        machine=machine,
        default_name=Path(file).stem if path is not None else "graph",
        folder=Path(file).resolve().parent if path is not None else None,
    )


def validate(
    raw: Any,
    *,
    file: str = "<graph>",
    lines: Lines | None = None,
    duplicates: Sequence[tuple[tuple[str, ...], int]] = (),
    overrides: Sequence[str] = (),
    mode: str | None = None,
    machine: str | None = None,
    default_name: str = "graph",
    folder: Path | None = None,
) -> Graph:
    """Validate a graph given as plain data (see `load_graph`); `folder` holds its plug-ins."""
    checker = _Validator(file, lines or {}, list(duplicates), folder)
    return checker.run(raw, list(overrides), mode, machine, default_name)


@dataclass
class _Overrides:
    """What `--set` changed, kept beside the user's data (never written into it)."""

    types: set[str] = field(default_factory=set)  # nodes whose type was set
    params: dict[str, set[str]] = field(default_factory=dict)  # node -> params set


class _Validator:
    def __init__(self, file: str, lines: Lines, duplicates: list, folder: Path | None) -> None:
        self.file, self.lines = file, lines
        self.issues: list[GraphIssue] = []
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
        self, raw: Any, overrides: list[str], mode: str | None, machine: str | None, name: str
    ) -> Graph:
        top = self._top(raw)
        entries = copy.deepcopy(top.nodes)  # --set edits this copy, never the caller's data
        changed = self._apply_overrides(entries, overrides)
        self._plugins(top.plugins)
        specs: dict[str, NodeSpec] = {}
        parsed: dict[str, NodeEntry] = {}
        for node, raw_entry in entries.items():
            spec, entry = self._node(str(node), raw_entry, top.machines, changed)
            if spec is not None and entry is not None:
                specs[spec.name], parsed[spec.name] = spec, entry
        name = top.name or name
        if not NAME.fullmatch(name):
            hint = f"it names the run folder: use {NAME_RULE}"
            self.add(f"graph name {name!r} is not allowed", fld="name", path=("name",), hint=hint)
        self.fail_if_any()
        self._wire(specs, parsed, mode or top.mode, top.queue, top.outage_s)
        self._check_cycles(specs)
        machines = {m: e.model_dump(exclude_none=True) for m, e in top.machines.items()}
        graph = Graph(name, mode or top.mode, specs, machines, self.file, self.notes, top.outage_s)
        graph.plugin_dirs = self.plugin_dirs
        graph.shared_memory = top.shared_memory
        if machine is not None and machine not in graph.machine_names():
            self._unknown_machine(machine, graph.machine_names())
        self.fail_if_any()
        return graph

    def _top(self, raw: Any) -> GraphFile:
        """The file's top level, checked; raises GraphError with every issue found."""
        if not isinstance(raw, dict):
            hint = "see graphs/default.yaml"
            self.add("a graph file must be a mapping with a `nodes:` section", hint=hint)
            self.fail_if_any()
        if "grid" in raw and "nodes" not in raw:
            hint = f"run it with `rvdslam sweep {self.file}`"
            self.add("this is a sweep file, not a graph", hint=hint)
            self.fail_if_any()
        top, issues = parse_graph(raw, self.lines)
        self.issues += issues
        if top is not None and not top.nodes:
            hint = "add a `nodes:` mapping of name -> {type: ...}"
            self.add("the graph has no nodes", fld="nodes", path=("nodes",), hint=hint)
        self.fail_if_any()
        assert top is not None
        return top

    def _unknown_machine(self, machine: str, known: list[str]) -> None:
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

    def _plugins(self, entries: list[str]) -> None:
        """`plugins:` folders (relative to the graph's folder) that `module:Class` types use."""
        for entry in entries:
            folder = Path(entry).expanduser()
            if not folder.is_absolute():
                folder = (self.folder or Path.cwd()) / folder
            if not folder.is_dir():
                self.add(
                    f"plug-in folder {entry!r} not found",
                    fld="plugins",
                    path=("plugins",),
                    hint="a list of folders, relative to the graph file",
                )
            elif folder.resolve() not in self.plugin_dirs:
                self.plugin_dirs.append(folder.resolve())

    def _apply_overrides(self, entries: dict[Any, Any], overrides: list[str]) -> _Overrides:
        changed = _Overrides()
        for item in overrides:
            try:
                node, key, value = parse_override(item)
            except ValueError as exc:
                self.add(str(exc))
                continue
            entry = entries.get(node)
            if entry is None:
                hint = did_you_mean(node, [str(n) for n in entries])
                self.add(f"--set {item!r}: no node named {node!r}", hint=hint)
                continue
            if not isinstance(entry, dict):
                continue  # reported with the node
            section, _, port = key.partition(".")
            if key in ("type", "machine", "process"):
                entry[key] = value
                if key == "type":
                    changed.types.add(node)
            elif section == "inputs" and port:
                if isinstance(entry.setdefault("inputs", {}) or {}, dict):
                    entry["inputs"] = {**(entry["inputs"] or {}), port: value}
            elif isinstance(entry.get("params") or {}, dict):
                entry["params"] = {**(entry.get("params") or {}), key: value}
                changed.params.setdefault(node, set()).add(key)
        return changed

    def _node(
        self, name: str, raw: Any, machines: dict[str, MachineEntry], changed: _Overrides
    ) -> tuple[NodeSpec | None, NodeEntry | None]:
        path = ("nodes", name)
        if not NAME.fullmatch(name):
            hint = f"it names keys and files: use {NAME_RULE}"
            self.add(f"node name {name!r} is not allowed", node=name, path=path, hint=hint)
            return None, None
        entry, issues = parse_node(name, raw, self.lines)
        self.issues += issues
        if entry is None:
            return None, None
        try:
            cls = resolve(entry.type, self.plugin_dirs)
        except UnknownNodeType as exc:
            self.add(str(exc), node=name, fld="type", path=(*path, "type"), hint=exc.hint)
            return None, None
        params_raw = dict(entry.params)
        if name in changed.types:
            set_by_cli = changed.params.get(name, set())
            dropped = [k for k in params_raw if k not in cls.Params.model_fields]
            dropped = [k for k in dropped if k not in set_by_cli]
            for k in dropped:
                params_raw.pop(k)
            if dropped:
                self.notes.append(
                    f"{name}: type set to {entry.type!r}; dropped params it does not "
                    f"take: {', '.join(dropped)}"
                )
        params = self._params(name, cls, params_raw, path)
        if entry.machine and machines and entry.machine not in machines:
            self.add(
                f"machine {entry.machine!r} is not in the graph's `machines:`",
                node=name,
                fld="machine",
                path=(*path, "machine"),
                hint=did_you_mean(entry.machine, list(machines), f"known: {', '.join(machines)}"),
            )
        compress = self._compress(name, cls, entry.compress, path)
        if params is None:
            return None, None
        spec = NodeSpec(name, entry.type, cls, params, {}, entry.machine, entry.process, compress)
        return spec, entry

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
                    self.add(
                        f"unknown param {top!r} for node type {cls.__name__}",
                        node=name,
                        fld=f"params.{key}",
                        path=(*path, "params", top),
                        hint=did_you_mean(
                            top,
                            fields,
                            f"it takes: {', '.join(fields)}" if fields else "it takes no params",
                        ),
                    )
                else:
                    self.add(
                        f"{err['msg']} (got {raw.get(top)!r})",
                        node=name,
                        fld=f"params.{key}",
                        path=(*path, "params", top),
                        hint=param_hint(cls, top),
                    )
            return None
        except TypeError as exc:
            self.add(f"bad params: {exc}", node=name, fld="params", path=(*path, "params"))
            return None

    def _compress(
        self, name: str, cls: type[Node], raw: str | dict[str, Any] | None, path: tuple[str, ...]
    ) -> dict[str, Compression]:
        """Each output's compression: one for all outputs, or a mapping port -> one."""
        if raw is None:
            return {}
        per_port = isinstance(raw, dict) and not set(raw) <= set(COMPRESS_KEYS)
        wanted = raw if per_port and isinstance(raw, dict) else dict.fromkeys(cls.outputs, raw)
        out = {}
        for port, value in wanted.items():
            fld = f"compress.{port}" if per_port else "compress"
            parsed = parse_compression(value)
            if port not in cls.outputs:
                self.add(
                    f"compress names unknown output {port!r}",
                    node=name,
                    fld="compress",
                    path=(*path, "compress"),
                    hint=f"outputs: {', '.join(cls.outputs)}",
                )
            elif isinstance(parsed, str):
                self.add(parsed, node=name, fld=fld, path=(*path, "compress", str(port)))
            else:
                out[port] = parsed
        return out

    def _wire(
        self,
        specs: dict[str, NodeSpec],
        parsed: dict[str, NodeEntry],
        mode: str,
        queue: int | None,
        outage_s: float,
    ) -> None:
        for spec in specs.values():
            inputs = parsed[spec.name].inputs
            path = ("nodes", spec.name, "inputs")
            if issubclass(spec.cls, Source) and inputs:
                self.add(
                    f"{spec.type} is a source and takes no inputs",
                    node=spec.name,
                    fld="inputs",
                    path=path,
                )
                continue
            for port, wiring in inputs.items():
                self._input(spec, specs, port, wiring, (mode, queue, outage_s), (*path, port))
            for port in spec.cls.required():
                if port not in inputs:
                    self.add(
                        f"required input {port!r} is not connected",
                        node=spec.name,
                        fld=f"inputs.{port}",
                        path=path,
                        hint=f"add `inputs: {{{port}: NODE/PORT}}` carrying "
                        f"{spec.cls.inputs[port].__name__}",
                    )
        self.fail_if_any()

    def _input(
        self,
        spec: NodeSpec,
        specs: dict[str, NodeSpec],
        port: str,
        wiring: InputEntry,
        defaults: tuple[str, int | None, float],
        path: tuple[str, ...],
    ) -> None:
        """One input's wiring; `defaults` are the graph's mode, queue and outage_s."""
        mode, queue, outage_s = defaults
        node, fld = spec.name, f"inputs.{port}"
        if port not in spec.cls.inputs:
            self.add(
                f"{spec.type} has no input {port!r}",
                node=node,
                fld=fld,
                path=path,
                hint=did_you_mean(
                    port, list(spec.cls.inputs), f"inputs: {', '.join(spec.cls.inputs) or 'none'}"
                ),
            )
            return
        in_mode = wiring.mode or mode
        in_queue = wiring.queue or queue or (DEFAULT_QUEUE if in_mode == "lossless" else 1)
        if wiring.keep_last is not None:
            if wiring.mode or wiring.queue:
                hint = "keep_last: N is a mode with its own queue: drop `mode:` and `queue:`"
                self.add("keep_last goes alone", node=node, fld=fld, path=path, hint=hint)
                return
            in_mode, in_queue = KEEP_LAST, wiring.keep_last
        if wiring.source == TELEMETRY:
            self._telemetry(spec, port, in_queue, path)
            return
        src = self._source(spec, specs, port, wiring.source, path)
        if src is not None:
            outage = outage_s if wiring.outage_s is None else wiring.outage_s
            src_port = wiring.source.split("/")[1]
            spec.inputs[port] = InputSpec(src.name, src_port, in_queue, in_mode, outage)

    def _telemetry(self, spec: NodeSpec, port: str, queue: int, path: tuple[str, ...]) -> None:
        if not issubclass(Status, spec.cls.inputs[port]):
            self.add(
                f"{TELEMETRY} carries Status but {port!r} takes {spec.cls.inputs[port].__name__}",
                node=spec.name,
                fld=f"inputs.{port}",
                path=path,
            )
            return
        spec.inputs[port] = InputSpec(TELEMETRY, "", queue, "realtime")

    def _source(
        self,
        spec: NodeSpec,
        specs: dict[str, NodeSpec],
        port: str,
        wiring: str,
        path: tuple[str, ...],
    ) -> NodeSpec | None:
        """The node feeding `spec`'s input `port` from `wiring` (NODE/PORT), if it fits."""
        node, fld = spec.name, f"inputs.{port}"
        if wiring.count("/") != 1:
            self.add(
                f"expected NODE/PORT, got {wiring!r}",
                node=node,
                fld=fld,
                path=path,
                hint="for example `camera/frames`",
            )
            return None
        src_name, src_port = wiring.split("/")
        src = specs.get(src_name)
        if src is None:
            self.add(
                f"wired to missing node {src_name!r}",
                node=node,
                fld=fld,
                path=path,
                hint=did_you_mean(src_name, list(specs), f"nodes: {', '.join(specs)}"),
            )
            return None
        if src_port not in src.cls.outputs:
            self.add(
                f"node {src_name!r} ({src.type}) has no output {src_port!r}",
                node=node,
                fld=fld,
                path=path,
                hint=did_you_mean(
                    src_port,
                    list(src.cls.outputs),
                    f"outputs: {', '.join(src.cls.outputs) or 'none'}",
                ),
            )
            return None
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
            return None
        return src

    def _check_cycles(self, specs: dict[str, NodeSpec]) -> None:
        needs = {
            name: {i.source_node for i in spec.inputs.values() if i.source_node != TELEMETRY}
            for name, spec in specs.items()
        }
        try:
            graphlib.TopologicalSorter(needs).prepare()
        except graphlib.CycleError as exc:
            cycle = list(reversed(exc.args[1]))  # each takes from the next
            self.add(
                "cycle: " + " <- ".join(cycle),
                node=cycle[0],
                fld="inputs",
                path=("nodes", cycle[0], "inputs"),
                hint="data must flow one way; remove one of these links",
            )


def _producers_hint(specs: dict[str, NodeSpec], consumed: type) -> str | None:
    ok = [
        f"{s.name}/{p}"
        for s in specs.values()
        for p, t in s.cls.outputs.items()
        if is_compatible(t, consumed)
    ]
    return f"outputs carrying {consumed.__name__}: {', '.join(ok)}" if ok else None
