"""Link options in the graph file (`outage_s`, `keep_last`, ...): what `check` accepts, and the clear error,
with the file line, of what it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from rvdslam.runtime.cli import main
from rvdslam.runtime.graph import load_graph
from tests.conftest import read_summary, rvdslam

GRAPH = """\
name: links
{top}nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser, params: {{count: 3}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser, inputs: {{frames: cam/frames}}}}
  sink:  {{type: "tests.nodes:SlowSink", machine: ground{node},
           inputs: {{frames: {{from: relay/frames{link}}}}}}}
"""


def write(tmp_path: Path, top: str = "", node: str = "", link: str = "") -> Path:
    path = tmp_path / "links.yaml"
    path.write_text(GRAPH.format(top=top, node=node, link=link))
    return path


def test_outage_s_per_link_and_graph_default(tmp_path: Path) -> None:
    g = load_graph(write(tmp_path, top="outage_s: 30\n", link=", outage_s: 5.5"))
    assert g.outage_s == 30 and g.nodes["sink"].inputs["frames"].outage_s == 5.5
    assert g.nodes["relay"].inputs["frames"].outage_s == 30  # the graph's default
    assert g.to_dict()["nodes"]["sink"]["inputs"]["frames"]["outage_s"] == 5.5
    assert load_graph(write(tmp_path)).nodes["sink"].inputs["frames"].outage_s == 0


@pytest.mark.parametrize(
    ("where", "fragments"),
    [
        ({"link": ", outage_s: -1"}, ["links.yaml:6", "sink.inputs.frames.outage_s", "-1"]),
        ({"link": ", outage_s: soon"}, ["sink.inputs.frames.outage_s", "'soon'"]),
        ({"top": "outage_s: 100000\n"}, ["links.yaml:2", "outage_s: bad outage_s 100000"]),
    ],
)
def test_bad_outage_s_is_refused(tmp_path: Path, capsys, where, fragments) -> None:
    assert main(["check", str(write(tmp_path, **where))]) == 2
    err = capsys.readouterr().err
    for fragment in [*fragments, "seconds a link to another machine may be down"]:
        assert fragment in err, err


@pytest.mark.parametrize(
    ("link", "fragments"),
    [
        (", keep_last: 0", ["sink.inputs.frames.keep_last", "whole number >= 1, got 0"]),
        (", keep_last: 3, mode: realtime", ["keep_last goes alone", "drop `mode:` and `queue:`"]),
    ],
)
def test_bad_keep_last_is_refused(tmp_path: Path, capsys, link, fragments) -> None:
    assert main(["check", str(write(tmp_path, link=link))]) == 2
    err = capsys.readouterr().err
    for fragment in ["links.yaml:6", *fragments]:
        assert fragment in err, err


def test_keep_last_drops_the_oldest_and_counts_them(tmp_path: Path) -> None:
    """A slow consumer in another process, fed far faster than it takes: it sees the newest
    frames in order, the last one among them, and every other one is counted as dropped."""
    count = 40
    graph = tmp_path / "keep.yaml"
    graph.write_text(f"""\
name: keep
nodes:
  cam:  {{type: "tests.nodes:FrameSource", params: {{count: {count}, width: 32, height: 24}}}}
  sink: {{type: "tests.nodes:SlowSink", process: far, params: {{delay_s: 0.02}},
          inputs: {{frames: {{from: cam/frames, keep_last: 2}}}}}}
""")
    out = tmp_path / "out"
    res = rvdslam("run", str(graph), "--out", str(out), "--quiet", timeout=120)
    assert res.returncode == 0, res.stderr
    link = read_summary(out)["nodes"]["sink"]["links"]["frames"]
    assert (link["mode"], link["capacity"], link["emitted"]) == ("keep_last", 2, count)
    assert link["dropped"] > 0 and link["received"] + link["dropped"] == count
    seen = json.loads((out / "seen.json").read_text())
    assert len(seen) == link["received"] and seen == sorted(seen) and seen[-1] == count - 1
    assert yaml.safe_load((out / "graph.yaml").read_text())["nodes"]["sink"]["inputs"] == {
        "frames": {"from": "cam/frames", "keep_last": 2}
    }
