"""Malformed graphs are rejected before anything runs, each with its own specific message."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rvdslam.runtime.cli import main

SRC = '"tests.nodes:FrameSource"'
SINK = '"tests.nodes:SlowSink"'
GOOD = f"""\
name: good
nodes:
  cam: {{type: {SRC}, params: {{count: 3}}}}
  sink: {{type: {SINK}, inputs: {{frames: cam/frames}}}}
"""

# (case, graph text, extra CLI args, expected fragments of the message)
CASES = [
    ("yaml_syntax", "nodes:\n  cam: {type: x\n  sink: [", [], ["YAML syntax error", ":3"]),
    ("no_nodes", "name: empty\n", [], ["the graph has no nodes"]),
    (
        "unknown_top_key",
        GOOD + "modes: realtime\n",
        [],
        ["unknown top-level key 'modes'", "did you mean 'mode'"],
    ),
    ("bad_mode", GOOD + "mode: fast\n", [], ["unknown mode 'fast'", "lossless, realtime"]),
    (
        "unknown_type",
        GOOD.replace(SINK, '"tests.nodes:NoSuchSink"'),
        [],
        ["sink.type", "NoSuchSink"],
    ),
    (
        "unknown_short_type",
        GOOD.replace(SINK, "trajectory_writr"),
        [],
        ["unknown node type 'trajectory_writr'", "did you mean 'trajectory_writer'"],
    ),
    (
        "unknown_param",
        GOOD.replace("{count: 3}", "{cuont: 3}"),
        [],
        ["cam.params.cuont", "unknown param 'cuont'", "did you mean 'count'"],
    ),
    (
        "wrong_param_type",
        GOOD.replace("{count: 3}", "{count: many}"),
        [],
        ["cam.params.count", "valid integer", "'many'"],
    ),
    (
        "out_of_range",
        GOOD.replace("{count: 3}", "{count: -5}"),
        [],
        ["cam.params.count", "greater than or equal to 0", "-5"],
    ),
    (
        "missing_required_input",
        GOOD.replace(", inputs: {frames: cam/frames}", ""),
        [],
        ["sink.inputs.frames", "required input 'frames' is not connected"],
    ),
    (
        "missing_node",
        GOOD.replace("cam/frames}", "camera/frames}"),
        [],
        ["wired to missing node 'camera'", "did you mean 'cam'"],
    ),
    (
        "missing_port",
        GOOD.replace("cam/frames}", "cam/frame}"),
        [],
        ["node 'cam'", "has no output 'frame'", "did you mean 'frames'"],
    ),
    (
        "unknown_input_port",
        GOOD.replace("inputs: {frames:", "inputs: {frame:"),
        [],
        ["has no input 'frame'", "did you mean 'frames'"],
    ),
    (
        "type_mismatch",
        f"""\
nodes:
  cam: {{type: {SRC}}}
  poses: {{type: "tests.nodes:PoseSink", inputs: {{poses: cam/frames}}}}
""",
        [],
        ["port type mismatch", "carries RGBDFrame", "takes Pose"],
    ),
    (
        "duplicate_names",
        GOOD + f"  sink: {{type: {SINK}, inputs: {{frames: cam/frames}}}}\n",
        [],
        ["duplicate node name 'sink'", ":5"],
    ),
    (
        "cycle",
        """\
nodes:
  a: {type: "tests.nodes:Relay", inputs: {frames: b/frames}}
  b: {type: "tests.nodes:Relay", inputs: {frames: a/frames}}
""",
        [],
        ["cycle:", "a <- b <- a"],
    ),
    ("unknown_machine_cli", GOOD, ["--machine", "grond"], ["unknown machine 'grond'"]),
    (
        "unknown_node_key",
        GOOD.replace("params: {count: 3}", "param: {count: 3}"),
        [],
        ["unknown key 'param'", "did you mean 'params'"],
    ),
    (
        "source_with_inputs",
        GOOD.replace("params: {count: 3}", "inputs: {frames: sink/frames}"),
        [],
        ["is a source and takes no inputs"],
    ),
    ("bad_set", GOOD, ["--set", "sink.delay_s"], ["expected NODE.PARAM=VALUE"]),
    (
        "set_unknown_node",
        GOOD,
        ["--set", "snk.delay_s=1"],
        ["no node named 'snk'", "did you mean 'sink'"],
    ),
    (
        "bad_queue",
        GOOD.replace("{frames: cam/frames}", "{frames: {from: cam/frames, queue: 0}}"),
        [],
        ["sink.inputs.frames.queue", "whole number >= 1"],
    ),
    (
        "unknown_input_key",
        GOOD.replace("{frames: cam/frames}", "{frames: {from: cam/frames, qeue: 2}}"),
        [],
        ["sink.inputs.frames", "unknown input key 'qeue'", ":4"],
    ),
    (
        "bad_input_mode",
        GOOD.replace("{frames: cam/frames}", "{frames: {from: cam/frames, mode: fast}}"),
        [],
        ["sink.inputs.frames.mode", "unknown mode 'fast'"],
    ),
    (
        "unknown_machine_key",
        "machines:\n  a: {lisen: tcp/127.0.0.1:7447}\n" + GOOD,
        [],
        [":2", "machines.a.lisen", "unknown machine key 'lisen'", "did you mean 'listen'"],
    ),
    (
        "bad_process",
        GOOD.replace("params: {count: 3}", "process: a b"),
        [],
        ["cam.process", "process must be a simple name, got 'a b'"],
    ),
    (
        "params_not_mapping",
        GOOD.replace("params: {count: 3}", "params: [3]"),
        [],
        ["cam.params", "params must be a mapping of name: value"],
    ),
]


@pytest.mark.parametrize("case,text,extra,fragments", CASES, ids=[c[0] for c in CASES])
def test_malformed_graph_is_rejected(tmp_path: Path, capsys, case, text, extra, fragments) -> None:
    path = tmp_path / f"{case}.yaml"
    path.write_text(text)
    assert main(["check", str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "nothing was run" in err
    for fragment in fragments:
        assert fragment in err, f"{case}: {fragment!r} not in:\n{err}"


def test_cases_have_distinct_messages() -> None:
    assert len(CASES) >= 12
    assert len({tuple(c[3]) for c in CASES}) == len(CASES)


def test_good_graph_passes_and_cli_exit_code(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(GOOD)
    bad.write_text(GOOD.replace("{count: 3}", "{count: -1}"))
    run = [sys.executable, "-m", "rvdslam.runtime.cli", "check"]
    ok = subprocess.run([*run, str(good)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "ok" in ok.stdout
    fail = subprocess.run([*run, str(bad)], capture_output=True, text=True)
    assert fail.returncode == 2
    assert "cam.params.count" in fail.stderr


def test_set_overrides_params_and_type(tmp_path: Path) -> None:
    from rvdslam.runtime.graph import load_graph

    path = tmp_path / "g.yaml"
    path.write_text(GOOD.replace(SINK, '"tests.nodes:SlowSink", params: {delay_s: 0.5}'))
    g = load_graph(path, overrides=["cam.count=7", "sink.delay_s=0.25"])
    assert g.nodes["cam"].params.count == 7
    assert g.nodes["sink"].params.delay_s == 0.25
    # switching a node's type drops the file's params the new type does not take, with a note
    g = load_graph(path, overrides=["sink.type=tests.nodes:CountingSink"])
    assert g.nodes["sink"].type == "tests.nodes:CountingSink"
    assert any("delay_s" in n for n in g.notes)


def test_set_leaves_the_callers_data_alone() -> None:
    """Overrides are applied to a copy; no marker is written into the user's dict."""
    import copy

    import yaml

    from rvdslam.runtime.graph import validate

    raw = yaml.safe_load(GOOD)
    before = copy.deepcopy(raw)
    g = validate(raw, overrides=["cam.count=7", "sink.type=tests.nodes:CountingSink"])
    assert raw == before
    assert g.nodes["cam"].params.count == 7


def test_where_plugins_were_found_is_not_part_of_the_fingerprint(tmp_path: Path) -> None:
    """Two machines with the graph in different folders still run the same graph."""
    from rvdslam.runtime.fingerprint import fingerprint
    from rvdslam.runtime.graph import load_graph

    graphs = []
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "g.yaml").write_text(GOOD)
        graphs.append(load_graph(tmp_path / folder / "g.yaml").to_dict())
    assert graphs[0]["plugins"] != graphs[1]["plugins"]
    assert fingerprint(graphs[0]) == fingerprint(graphs[1])
