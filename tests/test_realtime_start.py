"""A paced source primes the graph: a slow first `process` call (kernels loaded, first
allocations) costs no dropped frames, and the source's clock starts once it has settled."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.node import Emitted, Params, Sink
from tests.conftest import read_summary, rvdslam, write_graph
from tests.nodes import frame_number


class SlowFirstSink(Sink):
    """Records the frame numbers it sees; its first call sleeps `first_s` (a warm-up cost)."""

    class Params(Params):
        first_s: float = 1.5

    inputs = {"frames": RGBDFrame}

    def setup(self) -> None:
        self.seen: list[int] = []

    def process(self, port: str, msg: RGBDFrame) -> Emitted:
        if not self.seen:
            time.sleep(self.params.first_s)
        self.seen.append(frame_number(msg))
        return None

    def finish(self) -> Emitted:
        self.ctx.path("seen.json").write_text(json.dumps(self.seen))
        return None


FRAMES = 8


def graph(mode: str, cam_process: str = "") -> str:
    # 5 Hz: behind a 1.5 s first call an unprimed realtime link would drop frames 1 to 6
    where = f", process: {cam_process}" if cam_process else ""
    return f"""\
name: prime-{mode}
mode: {mode}
nodes:
  cam: {{type: "tests.nodes:FrameSource", params: {{count: {FRAMES}, rate_hz: 5,
         width: 64, height: 48}}{where}}}
  relay: {{type: "tests.nodes:Relay", inputs: {{frames: cam/frames}}}}
  sink: {{type: "tests.test_realtime_start:SlowFirstSink", inputs: {{frames: relay/frames}}}}
"""


@pytest.mark.parametrize("cam_process", ["", "sensor"], ids=["one process", "camera apart"])
def test_slow_first_call_two_hops_down_costs_no_frame(tmp_path: Path, cam_process: str) -> None:
    """Also with the camera in a process of its own (as bench/realtime runs it): it asks the
    main process whether the first frame has been handled."""
    out = tmp_path / "run"
    g = graph("realtime", cam_process)
    res = rvdslam("run", str(write_graph(tmp_path, g)), "--out", str(out))
    assert res.returncode == 0, res.stderr
    seen = json.loads((out / "seen.json").read_text())
    s = read_summary(out)
    # the second frame left only once the first had been handled at the end of the chain
    assert seen[:2] == [0, 1], seen
    assert s["nodes"]["cam"]["primed_s"] >= 1.5  # it waited for the sleep, which is a floor
    assert s["nodes"]["cam"]["out"] == FRAMES


def test_lossless_source_does_not_prime(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = rvdslam("run", str(write_graph(tmp_path, graph("lossless"))), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "seen.json").read_text()) == list(range(FRAMES))
    assert "primed_s" not in read_summary(out)["nodes"]["cam"]


@pytest.mark.parametrize("reply", ['"7"', "[1]", "true", "-3", "1.5", '{"n": 1}', "NaN", "x"])
def test_a_malformed_settled_reply_is_no_answer(reply: str) -> None:
    """A sibling's count is an int >= 0 or null; anything else is refused (as unheard), so a
    hostile or broken reply cannot fail the priming (it was summed) nor pass for a count."""
    from rvdslam.runtime.executor import settled_count

    with pytest.raises(ValueError):
        settled_count(reply)


def test_a_settled_reply_is_a_count_or_busy() -> None:
    from rvdslam.runtime.executor import settled_count

    assert settled_count("0") == 0 and settled_count("42") == 42 and settled_count("null") is None
