"""Graphs by name: `rvdslam run default` from any folder, `rvdslam graphs`, `rvdslam init DIR`.

A graph argument that is not an existing file but names a shipped graph (`default`,
`replay.yaml`) means that graph. `init` copies shipped graphs into a folder to edit; the
copies run as they are, because a relative input path falls back to the shipped data
(`NodeContext.input_path`: the run folder, the graph's folder, then the package's data).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from rvdslam.runtime.package import shipped_graph, shipped_graphs


class InitError(ValueError):
    """`init` cannot write what was asked (a usage error: nothing is overwritten)."""


def resolve_graph_arg(arg: str) -> str:
    """`arg` itself when it is a file (or does not name a shipped graph), else the shipped one."""
    if Path(arg).exists():
        return arg
    found = shipped_graph(arg) if "/" not in arg and "\\" not in arg else None
    return str(found) if found is not None else arg


def describe(path: Path) -> str:
    """The first comment line of a graph file, its one-line description."""
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""


def graphs_table() -> str:
    """`NAME  description` for every shipped graph."""
    paths = shipped_graphs()
    width = max((len(p.stem) for p in paths), default=0)
    rows = [f"{p.stem:<{width}}  {describe(p)}" for p in paths]
    return "\n".join(
        rows + ["", "run one: rvdslam run NAME  |  edit a copy: rvdslam init DIR NAME"]
    )


def init_folder(folder: Path, names: list[str], force: bool = False) -> list[Path]:
    """Copy shipped graphs `names` (default: default) into `folder`; returns the new files."""
    sources = []
    for name in names or ["default"]:
        src = shipped_graph(name)
        if src is None:
            known = ", ".join(p.stem for p in shipped_graphs())
            raise InitError(f"no shipped graph {name!r}; `rvdslam graphs` lists them: {known}")
        sources.append(src)
    targets = [folder / src.name for src in sources]
    existing = [t for t in targets if t.exists()]
    if existing and not force:
        raise InitError(
            f"{', '.join(map(str, existing))} already exist(s): nothing was written "
            "(--force overwrites)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    for src, dst in zip(sources, targets, strict=True):
        shutil.copyfile(src, dst)
    return targets
