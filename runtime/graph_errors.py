"""A graph's problems: `GraphIssue` (one, naming file, line, node and field) and `GraphError`.

Apart from the schema so that the command line can catch a `GraphError` without importing
pydantic and numpy: `rvdslam --help` then needs neither (0.2 s of its 0.3 s, measured with
`python -X importtime`).
"""

from __future__ import annotations

from dataclasses import dataclass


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
