"""Node registry: short names for built-in nodes, `package.module:Class` for any other.

Catalogs are dicts of ``short name -> "module:Class"`` advertised through the
`rvdslam.catalogs` entry point group, so the runtime knows no domain node by itself and
another package can add its own nodes by shipping a catalog.
"""

from __future__ import annotations

import difflib
import importlib
import os
import sys
from functools import cache
from importlib.metadata import entry_points

from rvdslam.runtime.node import Node


class UnknownNodeType(LookupError):
    """A type name that is neither a registered short name nor an importable class."""

    def __init__(self, name: str, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.name, self.hint = name, hint


@cache
def catalog() -> dict[str, str]:
    """Every registered short name and the class path it stands for."""
    names: dict[str, str] = {}
    for ep in entry_points(group="rvdslam.catalogs"):
        names.update(ep.load())
    return dict(sorted(names.items()))


def suggest(name: str, choices: list[str] | tuple[str, ...]) -> str | None:
    """The closest valid name, for 'did you mean' hints."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return close[0] if close else None


def resolve(type_name: str) -> type[Node]:
    """The node class for a short name or a `package.module:Class` path."""
    path = catalog().get(type_name, type_name)
    if ":" not in path:
        hint = suggest(type_name, list(catalog()))
        raise UnknownNodeType(
            type_name,
            f"unknown node type {type_name!r}",
            f"did you mean {hint!r}?" if hint else "run `rvdslam nodes` for the list",
        )
    module_name, _, class_name = path.partition(":")
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())  # user nodes next to the graph, as `python -m` would see them
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownNodeType(type_name, f"cannot import {module_name!r}: {exc}") from exc
    except Exception as exc:  # a plug-in with a bug must be named, not crash the loader
        raise UnknownNodeType(
            type_name, f"importing {module_name!r} failed: {type(exc).__name__}: {exc}"
        ) from exc
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise UnknownNodeType(type_name, f"{path!r} is not an rvdslam node class")
    return cls
