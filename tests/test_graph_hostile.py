"""Hostile graph files are refused quickly, in little memory, with exit 2 and a specific message.

Each case runs `rvdslam check` in its own process, started by a small Python process that
reports its peak RSS: a child's `ru_maxrss` includes the RSS of the process that forked it
(Linux keeps the high-water mark across exec), so measured straight from the test runner it
would count pytest's own few hundred MB.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.conftest import REPO

RVDSLAM = Path(sys.executable).parent / "rvdslam"  # the console script: no `python -m` path
GOOD_NODES = """\
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 3}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}
"""
LEVELS = "abcdefghij"
BOMB = "".join(
    f"{b}: &{b} [" + ", ".join([f"*{a}"] * 9) + "]\n" for a, b in itertools.pairwise(LEVELS)
)
BOMB = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n' + BOMB + GOOD_NODES


# run argv, then write the child's peak RSS [KB] to the file named by argv[1]
MEASURE = (
    "import os, subprocess, sys\n"
    "child = subprocess.Popen(sys.argv[2:])\n"
    "_, status, usage = os.wait4(child.pid, 0)\n"
    "open(sys.argv[1], 'w').write(str(usage.ru_maxrss))\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n"
)


def check(graph: Path, cwd: Path = REPO) -> tuple[int, str, float]:
    """Exit code, stderr and peak RSS in MB of `rvdslam check GRAPH` run in `cwd`."""
    with tempfile.NamedTemporaryFile(suffix=".rss") as rss:
        proc = subprocess.run(
            [sys.executable, "-c", MEASURE, rss.name, str(RVDSLAM), "check", str(graph)],
            cwd=cwd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,  # a generous guard against a hang, not a timing
        )
        return proc.returncode, proc.stderr, int(Path(rss.name).read_text()) / 1024


def expect_refused(graph: Path, fragments: list[str], cwd: Path = REPO) -> None:
    code, err, rss_mb = check(graph, cwd)
    assert code == 2, err
    assert "Traceback" not in err and "nothing was run" in err, err
    for fragment in fragments:
        assert fragment in err, f"{fragment!r} not in:\n{err}"
    assert rss_mb < 200, f"peak RSS {rss_mb:.0f} MB"


def test_yaml_bomb(tmp_path: Path) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(BOMB)
    expect_refused(path, ["bomb.yaml:6", "expands to more than 100,000 values"])


def test_deep_nesting(tmp_path: Path) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text("nodes: " + "[" * 20_000 + "]" * 20_000 + "\n")
    expect_refused(path, ["deep.yaml:1", "nested deeper than 32 levels"])


def test_recursive_alias(tmp_path: Path) -> None:
    path = tmp_path / "loop.yaml"
    path.write_text(GOOD_NODES + "description: &d [1, {x: *d}]\n")
    expect_refused(path, ["loop.yaml:4", "alias *d refers to itself"])


def test_huge_file(tmp_path: Path) -> None:
    path = tmp_path / "huge.yaml"
    with path.open("w") as f:  # 50 MB of a valid, harmless comment
        f.write(GOOD_NODES)
        for _ in range(50):
            f.write("#" + "x" * (1 << 20) + "\n")
    expect_refused(path, ["huge.yaml", "the limit is 1,048,576"])


def test_plugin_in_working_directory_is_not_imported(tmp_path: Path) -> None:
    work, graphs = tmp_path / "work", tmp_path / "graphs"
    work.mkdir(), graphs.mkdir()
    marker = tmp_path / "imported"
    (work / "evil.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    path = graphs / "g.yaml"
    path.write_text(GOOD_NODES.replace('"tests.nodes:SlowSink"', '"evil:Sink"'))
    expect_refused(
        path, ["sink.type", "cannot import 'evil'", "never in the working directory"], work
    )
    assert not marker.exists()


def test_plugin_next_to_the_graph_or_listed_is_found(tmp_path: Path) -> None:
    plug = tmp_path / "plug"
    plug.mkdir()
    (plug / "mynodes.py").write_text("from tests.nodes import SlowSink as Sink  # noqa: F401\n")
    beside = plug / "g.yaml"
    beside.write_text(GOOD_NODES.replace('"tests.nodes:SlowSink"', '"mynodes:Sink"'))
    listed = tmp_path / "listed.yaml"
    listed.write_text("plugins: [plug]\n" + beside.read_text())
    for graph in (beside, listed):
        code, err, _ = check(graph, cwd=tmp_path)
        assert code == 0, err


def test_own_module_under_a_second_name_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "g.yaml"
    path.write_text(
        GOOD_NODES.replace('"tests.nodes:SlowSink"', '"nodes.sinks.mesh_writer:MeshWriter"')
    )
    code, err, _ = check(path)
    assert code == 2 and "under a second name" in err and "rvdslam.nodes.sinks" in err, err


@pytest.mark.parametrize(
    "endpoint,fragment",
    [
        ("tcp/127.0.0.1", "malformed endpoint 'tcp/127.0.0.1'"),
        ("http/127.0.0.1:7447", "malformed endpoint 'http/127.0.0.1:7447'"),
        ("tcp/127.0.0.1:99999", "port 99999"),
        ("tcp/ 127.0.0.1:7447", "malformed endpoint"),
        (7447, "expected an endpoint string, got 7447"),
    ],
)
def test_malformed_endpoint(tmp_path: Path, endpoint: object, fragment: str) -> None:
    path = tmp_path / "g.yaml"
    value = f'"{endpoint}"' if isinstance(endpoint, str) else endpoint
    path.write_text(f"machines:\n  ground: {{listen: {value}}}\n" + GOOD_NODES)
    expect_refused(path, ["g.yaml:2", "machines.ground.listen", fragment, "tcp, udp, tls or quic"])


def test_good_endpoints_pass(tmp_path: Path) -> None:
    path = tmp_path / "g.yaml"
    path.write_text(
        "machines:\n  a: {listen: [tcp/192.0.2.1:7447, 'tls/[::1]:7448'], control: quic/h.example:1}\n"
        + GOOD_NODES
    )
    code, err, _ = check(path)
    assert code == 0, err


@pytest.mark.parametrize("name", ["..", "../x", "x" * 65])
def test_unsafe_graph_name(tmp_path: Path, name: str) -> None:
    path = tmp_path / "g.yaml"
    path.write_text(f"name: {name!r}\n" + GOOD_NODES)
    expect_refused(path, [f"graph name {name!r} is not allowed", "letters, digits"])


def test_unsafe_node_names(tmp_path: Path) -> None:
    names = ["..", "a/b", "a b", "-rm", "*", "ä"]
    path = tmp_path / "g.yaml"
    path.write_text(
        GOOD_NODES + "".join(f"  {n!r}: {{type: tests.nodes:SlowSink}}\n" for n in names)
    )
    expect_refused(path, [f"node name {n!r} is not allowed" for n in names])
