"""Node base classes: what a processing step declares and how the runtime calls it.

A node declares typed `inputs` and `outputs` (port name -> message class) and a pydantic
`Params` model. Node code is pure processing: it never touches Zenoh, threads or files it was
not asked to write, so a unit test can simply call it::

    box = BoxFilter(u_min=40, z_max=2.3)
    out = box.process("frames", frame)      # -> {"frames": filtered}

`process` and `finish` return the messages to emit: ``None``, a dict ``{port: message}`` or
an iterable of ``(port, message)`` pairs (several messages per port). Sources implement
`generate`, an iterator of the same.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict

from rvdslam.runtime.messages import Message

Emitted = Mapping[str, Message] | Iterable[tuple[str, Message]] | None


class Params(BaseModel):
    """Base of every node's params: unknown keys are errors, values are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


ParamsBase = Params  # for annotations inside Node, where `Params` is the node's own model


@dataclass
class NodeContext:
    """What the runtime tells a node about where it runs."""

    name: str = "node"
    graph: str = "graph"
    mode: str = "lossless"
    out_dir: Path = field(default_factory=Path.cwd)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("rvdslam"))
    graph_dir: Path | None = None  # the graph file's folder (None: a node built in code)
    # the outputs some node of the graph reads (None: not known, as for a node built in code)
    read_outputs: frozenset[str] | None = None
    # lends the arrays of a message to emit, or None (`Outlet.lend`); set by the runtime
    lender: Callable[[str, dict[str, Any]], dict[str, Any] | None] | None = None

    def in_loan(self, port: str, **arrays: Any) -> dict[str, Any]:
        """`arrays` (name=array or None) for a message on `port`, copied into a loan when one
        is lent (then the copy is made here, before a paced source's wait, not in the send),
        else themselves."""
        given = {k: v for k, v in arrays.items() if v is not None}
        specs = {k: (v.shape, v.dtype) for k, v in given.items()}
        lent = self.lender(port, specs) if self.lender is not None and given else None
        if lent is None:
            return arrays
        for k, v in given.items():
            lent[k][...] = v
        return {**arrays, **lent}

    def is_read(self, port: str) -> bool:
        """Whether output `port` has a reader, so a node may skip costly work nobody receives."""
        return self.read_outputs is None or port in self.read_outputs

    def path(self, relative: str | Path) -> Path:
        """A path for an output file: relative paths land in the run folder."""
        p = Path(relative)
        return p if p.is_absolute() else self.out_dir / p

    def input_path(self, relative: str | Path) -> Path:
        """A path for an input file, the one rule for every node: a relative path is looked up
        in the run folder (another node of the run may write it), next to the graph file, then
        in the installed package's shipped data; the first that exists, else the graph's."""
        from rvdslam.runtime.package import ROOT  # deferred: the package module is small

        p = Path(relative)
        if p.is_absolute():
            return p
        here = self.graph_dir if self.graph_dir is not None else Path.cwd()
        for base in (self.out_dir, here, ROOT):
            if (base / p).exists():
                return base / p
        return here / p


class Node:
    """A processing step. Subclass `Source`, `Processor` or `Sink`."""

    kind: ClassVar[str] = "node"
    Params: ClassVar[type[ParamsBase]] = Params
    inputs: ClassVar[dict[str, type[Message]]] = {}
    outputs: ClassVar[dict[str, type[Message]]] = {}
    required_inputs: ClassVar[tuple[str, ...] | None] = None  # None: every input is required
    # params `rvdslam param set` may change while the node runs (applied between messages)
    live_params: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        params: ParamsBase | Mapping[str, Any] | None = None,
        *,
        context: NodeContext | None = None,
        **overrides: Any,
    ) -> None:
        if isinstance(params, ParamsBase):
            self.params = params.model_copy(update=overrides) if overrides else params
        else:
            self.params = self.Params(**{**dict(params or {}), **overrides})
        self.ctx = context or NodeContext(name=type(self).__name__.lower())
        self.setup()

    # --- hooks a node may override ------------------------------------------------------
    def setup(self) -> None:
        """Allocate state from `self.params` (called by __init__ and by `reset`)."""

    def process(self, port: str, msg: Message) -> Emitted:
        """Handle one message that arrived on input `port`."""
        raise NotImplementedError(f"{type(self).__name__} does not process input {port!r}")

    def finish(self) -> Emitted:
        """End of stream on every input: flush and return any last messages."""
        return None

    def reset(self) -> None:
        """Forget all state, as if the node had just been built."""
        self.setup()

    def close(self) -> None:
        """Release resources (files, windows); called once, after `finish` or on abort."""

    def summary(self) -> dict[str, Any]:
        """Extra figures for the run's summary.json (metrics, counters)."""
        return {}

    # --- introspection ------------------------------------------------------------------
    @classmethod
    def required(cls) -> tuple[str, ...]:
        return tuple(cls.inputs) if cls.required_inputs is None else cls.required_inputs

    @classmethod
    def doc(cls) -> str:
        return (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""


class Processor(Node):
    """A node with inputs and outputs: it turns messages into messages."""

    kind = "processor"


class Sink(Node):
    """A node with inputs only (writers, viewers, evaluators)."""

    kind = "sink"
    outputs: ClassVar[dict[str, type[Message]]] = {}


class Source(Node):
    """A node that produces messages on its own (drivers, readers, generators).

    `rate_hz` is the sensor rate: in realtime mode the runtime paces emission by message
    stamps (or by `rate_hz` when stamps do not advance); in lossless mode it runs as fast as
    its consumers take.
    """

    kind = "source"
    inputs: ClassVar[dict[str, type[Message]]] = {}

    def generate(self) -> Iterator[Emitted]:
        """Yield what to emit, one step at a time, until the source is exhausted."""
        raise NotImplementedError

    def length(self) -> int | None:
        """How many steps `generate` will yield, when known (for progress display)."""
        return None

    def process(self, port: str, msg: Message) -> Emitted:  # pragma: no cover - no inputs
        raise NotImplementedError("sources have no inputs")


def iter_emitted(emitted: Emitted) -> Iterator[tuple[str, Message]]:
    """Normalise what a node returned into (port, message) pairs."""
    if emitted is None:
        return iter(())
    if isinstance(emitted, Mapping):
        return iter(emitted.items())
    return iter(emitted)
