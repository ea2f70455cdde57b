"""`rvdslam graph`: a graph drawn with its machines and process groups, with and without Graphviz."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rvdslam.runtime.graph import load_graph
from rvdslam.runtime.graph_draw import columns, draw, to_dot
from rvdslam.runtime.package import shipped_graph
from tests.conftest import rvdslam

PNG = b"\x89PNG\r\n\x1a\n"


def test_dot_text_has_machines_edges_and_telemetry() -> None:
    dot = to_dot(load_graph(shipped_graph("split")))
    assert 'subgraph "cluster_chaser"' in dot and 'subgraph "cluster_ground"' in dot
    assert '"box" -> "tracker" [label="frames -> frames"]' in dot
    dot = to_dot(load_graph(shipped_graph("default")))
    assert '"@telemetry" -> "report" [style=dashed, label="status"]' in dot


def test_the_pure_python_layout_draws_without_graphviz(tmp_path: Path) -> None:
    graph = load_graph(shipped_graph("default"))
    cols = columns(graph)
    assert cols["camera"] == 0 and cols["box"] == 1 and cols["mesh"] == cols["mapper"] + 1
    out = tmp_path / "g.png"
    assert draw(graph, out, "matplotlib") == "matplotlib"
    assert out.read_bytes().startswith(PNG) and out.stat().st_size > 10_000


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz not installed (make installs it)")
def test_graphviz_draws_png_and_svg(tmp_path: Path) -> None:
    graph = load_graph(shipped_graph("split"))
    for name in ("g.png", "g.svg"):
        assert draw(graph, tmp_path / name) == "graphviz"
    assert (tmp_path / "g.png").read_bytes().startswith(PNG)
    assert "machine chaser" in (tmp_path / "g.svg").read_text()


def test_the_command_draws_a_shipped_graph_and_refuses_a_bad_one(tmp_path: Path) -> None:
    out = tmp_path / "g.png"
    res = rvdslam("graph", "split", "--out", str(out), "--engine", "matplotlib")
    assert res.returncode == 0 and res.stdout.strip() == f"wrote {out} (matplotlib)", res.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nnodes:\n  a: {type: nope}\n")
    res = rvdslam("graph", str(bad), "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "nope" in res.stderr
    assert not (tmp_path / "x.png").exists()
