"""Node registry: short names for built-in nodes, `package.module:Class` for any other.

Catalogs are dicts of ``short name -> "module:Class"`` advertised through the
`rvdslam.catalogs` entry point group, so the runtime knows no domain node by itself and
another package can add its own nodes by shipping a catalog.

Plug-in modules come from the installed packages and PYTHONPATH, or from the folders a graph
names (its own folder and its `plugins:` list) - never from the working directory, so
`rvdslam check` in a folder of someone else's files runs none of their code.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from functools import cache
from importlib.machinery import PathFinder
from importlib.metadata import entry_points
from pathlib import Path
from types import ModuleType

from rvdslam.runtime.node import Node

PACKAGE = "rvdslam"
SUBPACKAGES = ("runtime", "nodes")  # the folders of a checkout that are rvdslam.runtime, .nodes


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


def suggest(name: str, choices: Sequence[str]) -> str | None:
    """The closest valid name, for 'did you mean' hints."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return close[0] if close else None


def did_you_mean(name: str, choices: Sequence[str], otherwise: str | None = None) -> str | None:
    """A "did you mean 'x'?" hint for `name`, or `otherwise` when nothing is close."""
    close = suggest(name, choices)
    return f"did you mean {close!r}?" if close else otherwise


def _import(module_name: str, plugin_dirs: Sequence[Path]) -> ModuleType:
    """Import from sys.path, else load the top-level package from one of `plugin_dirs`.

    The plug-in folders are searched without being put on sys.path, so they cannot shadow an
    installed module and nothing else the process imports later comes from them.
    """
    top = module_name.partition(".")[0]
    if top not in sys.modules and importlib.util.find_spec(top) is None:
        for folder in plugin_dirs:
            spec = PathFinder.find_spec(top, [str(folder)])
            if spec is not None and spec.loader is not None:
                module = importlib.util.module_from_spec(spec)
                sys.modules[top] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[top]
                    raise
                break
    return importlib.import_module(module_name)


def _check_import_name(type_name: str, cls: type) -> None:
    """One import name per module: our own nodes only as `rvdslam.…`, never as `nodes.…`.

    Two names would load the file twice, and its message classes would exist twice.
    """
    module = sys.modules[cls.__module__]
    if cls.__module__.partition(".")[0] not in SUBPACKAGES or module.__file__ is None:
        return
    try:
        own = importlib.util.find_spec(f"{PACKAGE}.{cls.__module__}")
    except ImportError:
        return
    if own is not None and own.origin and Path(own.origin) == Path(module.__file__):
        raise UnknownNodeType(
            type_name,
            f"{type_name!r} loads rvdslam's own module under a second name",
            f"write it as '{PACKAGE}.{cls.__module__}:{cls.__name__}' or use its short name",
        )


def resolve(type_name: str, plugin_dirs: Sequence[Path] = ()) -> type[Node]:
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
    try:
        module = _import(module_name, plugin_dirs)
    except ImportError as exc:
        where = ", ".join(str(d) for d in plugin_dirs) or "no graph folder"
        raise UnknownNodeType(
            type_name,
            f"cannot import {module_name!r}: {exc}",
            f"plug-ins are found on PYTHONPATH, in the graph's folder or its `plugins:` "
            f"list (searched: {where}); never in the working directory",
        ) from exc
    except Exception as exc:  # a plug-in with a bug must be named, not crash the loader
        raise UnknownNodeType(
            type_name, f"importing {module_name!r} failed: {type(exc).__name__}: {exc}"
        ) from exc
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise UnknownNodeType(type_name, f"{path!r} is not an rvdslam node class")
    _check_import_name(type_name, cls)
    return cls
