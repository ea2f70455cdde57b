"""The command line: node catalogue, help, endpoints from a hosts file, graphs by name, the
one rule for relative paths, a closed pipe."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from rvdslam.nodes.drivers import backends
from rvdslam.runtime.cli import _endpoints, build_parser, main
from rvdslam.runtime.graph import load_graph
from rvdslam.runtime.registry import catalog, resolve
from tests.conftest import CLI, REPO, read_summary, rvdslam


def test_every_builtin_node_loads_and_documents_itself(capsys) -> None:
    assert main(["nodes"]) == 0
    listing = capsys.readouterr().out
    missing = backends.missing()  # sensor nodes whose library is not installed here
    for line in listing.splitlines():
        if "cannot load" in line:
            name = line.split()[0]
            assert name in missing and missing[name] in line, line
    for name in catalog():
        if name in missing:
            continue
        cls = resolve(name)
        assert name in listing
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
    [
        *("run", "check", "nodes", "ctl", "status", "sweep", "scenario", "record", "eval"),
        *("view", "graphs", "init"),
    ],
)
def test_every_command_has_help(command: str) -> None:
    res = rvdslam(command, "--help", timeout=60)
    assert res.returncode == 0, res.stderr
    assert "usage:" in res.stdout


def run_elsewhere(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """The CLI started from a folder that is not the checkout."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [*CLI, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )


def test_shipped_graphs_by_name_from_any_folder_and_init(tmp_path: Path, capsys) -> None:
    assert main(["graphs"]) == 0  # in-process where no other folder is needed
    listed = capsys.readouterr().out
    assert listed.startswith("default ") and "\nreplay " in listed and "The main job" in listed
    res = run_elsewhere(tmp_path, "check", "replay")
    assert res.returncode == 0, res.stderr
    assert "graph 'replay', 7 nodes" in res.stdout
    res = run_elsewhere(tmp_path, "init", "mine", "default", "replay")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "mine" / "default.yaml").read_text() == (
        REPO / "graphs" / "default.yaml"
    ).read_text()
    assert main(["init", str(tmp_path / "mine")]) == 2
    assert "nothing was written" in capsys.readouterr().err
    assert main(["init", str(tmp_path / "mine"), "nope"]) == 2
    assert "no shipped graph 'nope'" in capsys.readouterr().err
    # the copy runs as it is: its recording comes from the shipped data
    out = tmp_path / "run"
    res = run_elsewhere(
        tmp_path / "mine", "run", "replay.yaml", "--set", "camera.stop=3", "--out", str(out)
    )
    assert res.returncode == 0, res.stderr
    assert read_summary(out)["nodes"]["camera"]["summary"]["read"] == 3


def test_relative_inputs_are_found_next_to_the_graph_from_any_folder(tmp_path: Path) -> None:
    arc = REPO / "recordings" / "scenario-arc"
    rec = tmp_path / "study" / "data" / "arc"
    (rec / "depth").mkdir(parents=True)
    (rec / "rgb").mkdir()
    for name in ("intrinsics.txt", "scale.txt", "target.ply"):
        shutil.copy(arc / name, rec / name)
    for name in ("depth.txt", "rgb.txt", "groundtruth.txt"):
        lines = (arc / name).read_text().splitlines(keepends=True)
        (rec / name).write_text("".join(lines[:7]))  # two comment lines, five entries
    for kind in ("depth", "rgb"):
        for line in (rec / f"{kind}.txt").read_text().splitlines()[2:]:
            shutil.copy(arc / line.split()[1], rec / line.split()[1])
    graph = tmp_path / "study" / "graph.yaml"
    graph.write_text(
        "name: study\nnodes:\n"
        # in a process of its own too: the worker reads a copy of the graph in the run folder
        "  camera: {type: tum_reader, process: reader, params: {path: data/arc}}\n"
        "  tracker: {type: ground_truth, inputs: {frames: camera/frames}}\n"
        "  eval: {type: evaluator, inputs: {poses: tracker/poses},"
        " params: {gt_mesh: data/arc/target.ply}}\n"
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    res = run_elsewhere(elsewhere, "run", str(graph), "--out", str(tmp_path / "run"))
    assert res.returncode == 0, res.stderr
    s = read_summary(tmp_path / "run")
    assert s["nodes"]["camera"]["summary"]["path"] == str(rec)
    assert s["nodes"]["camera"]["summary"]["read"] == 5
    notes = s["nodes"]["eval"]["summary"]["notes"]
    assert not [n for n in notes if "does not exist" in n]  # the gt mesh was found


def test_a_closed_pipe_is_no_traceback(tmp_path: Path) -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has gone before anything is written: EPIPE
    try:
        res = subprocess.run(
            [*CLI, "graphs"], cwd=REPO, stdout=write_end, stderr=subprocess.PIPE, text=True
        )
    finally:
        os.close(write_end)
    assert "Traceback" not in res.stderr and "BrokenPipeError" not in res.stderr, res.stderr
    assert res.returncode == 141


def test_run_log_is_written_for_a_run_on_a_terminal(tmp_path: Path) -> None:
    import pty

    graph = tmp_path / "g.yaml"
    graph.write_text(
        "name: tty\nnodes:\n"
        '  cam: {type: "tests.nodes:FrameSource", params: {count: 30, width: 32, height: 24}}\n'
        '  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}}\n'
    )
    master, slave = pty.openpty()  # stderr on a terminal: the live progress display
    try:
        res = subprocess.run(
            [*CLI, "run", str(graph), "--out", str(tmp_path / "run")],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=slave,
            text=True,
            timeout=240,
        )
    finally:
        os.close(slave)
        os.close(master)
    assert res.returncode == 0
    log = (tmp_path / "run" / "run.log").read_text()
    assert "INFO rvdslam: completed in" in log and "rates: cam " in log
