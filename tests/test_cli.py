"""The command line: node catalogue, help, endpoints from a hosts file."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvdslam.runtime.cli import _endpoints, build_parser, main
from rvdslam.runtime.graph import load_graph
from rvdslam.runtime.registry import catalog, resolve
from tests.conftest import rvdslam


def test_every_builtin_node_loads_and_documents_itself(capsys) -> None:
    assert main(["nodes"]) == 0
    listing = capsys.readouterr().out
    for name in catalog():
        cls = resolve(name)
        assert name in listing and "cannot load" not in listing
        assert cls.doc(), f"{name} has no docstring"
        assert main(["nodes", name]) == 0
        detail = capsys.readouterr().out
        for key, field in cls.Params.model_fields.items():
            assert key in detail
            assert field.description, f"{name}.{key} has no description"


def test_unknown_node_name_suggests(capsys) -> None:
    assert main(["nodes", "difodoo"]) == 2
    assert "did you mean 'difodo'" in capsys.readouterr().err


def test_hosts_file_gives_this_machine_its_endpoints(tmp_path: Path) -> None:
    hosts = tmp_path / "hosts.yaml"
    hosts.write_text(
        "chaser: {listen: tcp/127.0.0.1:7001, control: tcp/127.0.0.1:7002}\n"
        "ground: {listen: tcp/127.0.0.1:7003, control: tcp/127.0.0.1:7004}\n"
    )
    graph_file = tmp_path / "g.yaml"
    graph_file.write_text(
        "nodes:\n"
        '  cam: {type: "tests.nodes:FrameSource", machine: chaser}\n'
        '  sink: {type: "tests.nodes:SlowSink", machine: ground, inputs: {frames: cam/frames}}\n'
    )
    args = build_parser().parse_args(
        ["run", str(graph_file), "--machine", "chaser", "--hosts", str(hosts)]
    )
    ep = _endpoints(args, load_graph(graph_file))
    assert ep["listen"] == ["tcp/127.0.0.1:7001"] and ep["control_listen"] == ["tcp/127.0.0.1:7002"]
    assert ep["connect"] == ["tcp/127.0.0.1:7003"] and ep["control_connect"] == [
        "tcp/127.0.0.1:7004"
    ]


@pytest.mark.parametrize(
    "command",
    ["run", "check", "nodes", "ctl", "status", "sweep", "scenario", "record", "eval", "view"],
)
def test_every_command_has_help(command: str) -> None:
    res = rvdslam(command, "--help", timeout=60)
    assert res.returncode == 0, res.stderr
    assert "usage:" in res.stdout
