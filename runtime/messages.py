"""The message base class and the runtime's own message, `Status`.

Every message is a dataclass of scalars, small JSON-able values and numpy arrays, so the
codec (`rvdslam.runtime.codec`) can send it as a small header plus raw array buffers.
Arrays received from the bus are read-only views into the payload: copy before writing.
Subclasses register themselves by class name, which is how the codec finds them; the
message types of a domain live with its nodes, not here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar


@dataclass(kw_only=True)
class Message:
    """Base of every message: a sequence number and a timestamp in seconds."""

    seq: int = 0
    stamp: float = 0.0

    registry: ClassVar[dict[str, type[Message]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        Message.registry[cls.__name__] = cls

    def replace(self, **changes: Any) -> Message:
        """A shallow copy with some fields changed (keeps the subclass)."""
        return dataclasses.replace(self, **changes)


@dataclass(kw_only=True)
class Status(Message):
    """A node's state and counters, as telemetry publishes it."""

    node: str = ""
    state: str = ""
    values: dict[str, Any] = field(default_factory=dict)


def is_compatible(produced: type[Message], consumed: type[Message]) -> bool:
    """Whether an output of type `produced` may feed an input of type `consumed`."""
    return issubclass(produced, consumed)
