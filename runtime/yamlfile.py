"""YAML files written by someone else: size, nesting and alias expansion capped; key lines.

PyYAML on its own expands a "billion laughs" file of aliases without bound (about 100 MB/s of
memory) and composes nested collections recursively (20,000 `[` raise RecursionError). The
event stream is read first, without building anything, and a file over a limit is refused
with the line where it went over.
"""

from __future__ import annotations

from typing import Any

import yaml

MAX_BYTES = 1 << 20  # a graph file is a few KB; the largest shipped one is under 4 KB
MAX_DEPTH = 32  # a graph nests 5 deep (nodes.NAME.inputs.PORT.from); params a few more
MAX_NODES = 100_000  # values after alias expansion; a big sweep grid is a few thousand

Lines = dict[tuple[str, ...], int]


class YamlLimitError(ValueError):
    """A file refused before parsing: too big, too deep, too many values, or a recursive alias."""

    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.line = line


def check_limits(text: str) -> None:
    """Raise YamlLimitError if `text` is too big, nests too deep or expands too far."""
    if len(text) > MAX_BYTES:
        raise YamlLimitError(f"file is {len(text):,} bytes; the limit is {MAX_BYTES:,}")
    sizes: dict[str, int] = {}  # anchor -> values it expands to
    open_: list[tuple[str | None, list[int]]] = []  # collections being read: anchor, size
    total = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        line = event.start_mark.line + 1 if event.start_mark else None
        if isinstance(event, yaml.CollectionStartEvent):
            if len(open_) >= MAX_DEPTH:
                raise YamlLimitError(f"nested deeper than {MAX_DEPTH} levels", line)
            open_.append((event.anchor, [1]))
            continue
        if isinstance(event, yaml.CollectionEndEvent):
            anchor, (n,) = open_.pop()
        elif isinstance(event, yaml.ScalarEvent):
            anchor, n = event.anchor, 1
        elif isinstance(event, yaml.AliasEvent):
            if event.anchor not in sizes and any(a == event.anchor for a, _ in open_):
                raise YamlLimitError(f"alias *{event.anchor} refers to itself", line)
            anchor, n = None, sizes.get(event.anchor or "", 1)
        else:
            continue
        if anchor:
            sizes[anchor] = n
        if open_:
            open_[-1][1][0] += n
        total = open_[0][1][0] if open_ else total + n
        if total > MAX_NODES:
            raise YamlLimitError(
                f"expands to more than {MAX_NODES:,} values (aliases repeat their anchor)", line
            )


def load(text: str) -> tuple[Any, Lines, list[tuple[tuple[str, ...], int]]]:
    """Data, line of every mapping key by path, and duplicate keys (YAML loaders drop them).

    Raises YamlLimitError (see `check_limits`) or yaml.YAMLError.
    """
    check_limits(text)
    lines: Lines = {}
    duplicates: list[tuple[tuple[str, ...], int]] = []
    todo: list[tuple[yaml.Node, tuple[str, ...]]] = []
    root = yaml.compose(text, Loader=yaml.SafeLoader)
    if root is not None:
        todo.append((root, ()))
    while todo:
        node, path = todo.pop()
        if not isinstance(node, yaml.MappingNode):
            continue
        seen: set[str] = set()
        for key, value in node.value:
            k = str(key.value)
            here = (*path, k)
            if k in seen:
                duplicates.append((here, key.start_mark.line + 1))
            seen.add(k)
            lines.setdefault(here, key.start_mark.line + 1)
            todo.append((value, here))
    duplicates.sort(key=lambda d: d[1])
    return yaml.safe_load(text), lines, duplicates
