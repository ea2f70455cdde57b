"""Work off the main process: a graph split over two process groups runs, every frame arrives,
and each node's time per message is split into CPU, waiting for a core and blocked."""

from __future__ import annotations

import json
from pathlib import Path

from tests.conftest import read_summary, rvdslam, write_graph

FRAMES = 12

# the source in one group, a relay in the main process, the sink in another group: each
# process must learn both others' sessions (their `run_info` replies must not merge)
TWO_GROUPS = f"""\
name: two-groups
nodes:
  cam: {{type: "tests.nodes:FrameSource", process: a, params: {{count: {FRAMES},
         width: 64, height: 48}}}}
  relay: {{type: "tests.nodes:Relay", inputs: {{frames: cam/frames}}}}
  sink: {{type: "tests.nodes:SlowSink", process: b, inputs: {{frames: relay/frames}},
          params: {{path: seen.json, delay_s: 0.02}}}}
"""


def test_two_process_groups_beside_the_main_one(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, TWO_GROUPS)), "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "seen.json").read_text()) == list(range(FRAMES))
    s = read_summary(out)
    assert set(s["processes"]) == {"main", "a", "b"}
    assert {n: e["process"] for n, e in s["nodes"].items()} == {
        "cam": "a",
        "relay": None,
        "sink": "b",
    }
    sink = s["nodes"]["sink"]
    # it sleeps in `process`: that time is neither CPU nor waiting for a core
    assert sink["busy_s"] > sink["cpu_s"] + sink["core_wait_s"]
    assert sink["core_wait_s"] >= 0 and sink["waited_s"] >= 0
