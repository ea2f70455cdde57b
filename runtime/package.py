"""The installed package itself: its version and the files it ships (graphs, sample data).

The repository root is the `rvdslam` package (pyproject.toml), so the shipped folders sit next
to `runtime/` in a checkout and in an installed wheel alike. `importlib.resources` cannot be
used for them: they are namespace packages, and on Python 3.11 `files()` fails on one in an
editable install (NotADirectoryError from MultiplexedPath).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GRAPHS = ROOT / "graphs"
RECORDINGS = ROOT / "recordings"


def package_version() -> str:
    """The installed distribution's version, or 'unknown' when run from a bare source tree."""
    try:
        return version("rvdslam")
    except PackageNotFoundError:
        return "unknown"


def shipped_graph(name: str) -> Path | None:
    """A shipped graph by name (`default` or `default.yaml`), or None if there is none."""
    path = GRAPHS / (name if name.endswith(".yaml") else f"{name}.yaml")
    return path if path.is_file() and path.parent == GRAPHS else None


def shipped_graphs() -> list[Path]:
    """Every shipped graph file, sorted by name."""
    return sorted(GRAPHS.glob("*.yaml"))
