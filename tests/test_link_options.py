"""Link options in the graph file (`outage_s`, ...): what `check` accepts, and the clear error,
with the file line, of what it refuses."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvdslam.runtime.cli import main
from rvdslam.runtime.graph import load_graph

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
