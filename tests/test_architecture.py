"""The layering rules: the runtime knows no domain, the domain library imports no node."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOMAIN_TYPES = ("RGBDFrame", "PosedFrame", "Pose", "Mesh", "PointCloud")
# words that would mean the runtime knows what it is running
DOMAIN_WORDS = re.compile(r"\b(tumbl\w*|satellite|thesis|chaser|tracker|slam|kinect)\b", re.I)


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_runtime_imports_no_node_and_names_no_domain_type() -> None:
    for path in sorted((REPO / "runtime").rglob("*.py")):
        mods = imported_modules(path)
        assert not [m for m in mods if m.startswith("rvdslam.nodes")], f"{path} imports nodes"
        code = path.read_text()
        for name in DOMAIN_TYPES:
            assert not re.search(rf"\b{name}\b", code), f"{path} names the domain type {name}"
        words = DOMAIN_WORDS.findall(code)
        assert not words, f"{path} mentions the domain: {sorted(set(words))}"


def test_library_imports_no_node() -> None:
    for path in sorted((REPO / "nodes" / "lib").rglob("*.py")):
        bad = [
            m
            for m in imported_modules(path)
            if m.startswith("rvdslam.nodes") and not m.startswith("rvdslam.nodes.lib")
        ]
        assert not bad, f"{path} imports {bad}: the library layer must not depend on nodes"
