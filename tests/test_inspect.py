"""The inspection verbs on a running graph: topics, echo, hz, param get|set, logs.

A real run in its own process (source -> depth_range -> a sink that writes each frame's count
of valid depth pixels); the verbs are real processes too. `param set filt.z_min 1.5` must
change what the filter emits mid-run: every frame before keeps its depth at 1 m (all of its 768
pixels but the 3 or 4 that carry the frame number), every frame the sink writes after the set
has none (but that frame-number pixel once it passes 1.5).
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import pytest

from tests.conftest import rvdslam, spawn

SINK = '''
import numpy as np
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.node import Sink


class DepthCount(Sink):
    """Writes `seq count` of valid depth pixels per frame, flushed."""

    inputs = {"frames": RGBDFrame}

    def setup(self):
        self.file = None

    def process(self, port, msg):
        if self.file is None:
            self.file = open(self.ctx.path("counts.txt"), "a")
            self.ctx.log.info("first frame: %d valid pixels", np.count_nonzero(msg.depth))
        self.file.write(f"{msg.seq} {np.count_nonzero(msg.depth)}\\n")
        self.file.flush()
'''


def counts(out: Path) -> list[tuple[int, int]]:
    path = out / "counts.txt"
    if not path.exists():
        return []
    return [tuple(map(int, line.split())) for line in path.read_text().splitlines()[:-1]]


def wait_for(check, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.2)


@pytest.fixture
def live_run(tmp_path: Path):
    name = f"inspect-{uuid.uuid4().hex[:6]}"  # other runs may be active on this host
    (tmp_path / "depthcount.py").write_text(SINK)
    graph = tmp_path / "graph.yaml"
    graph.write_text(
        f"name: {name}\nmode: realtime\nnodes:\n"
        '  camera: {type: "tests.nodes:FrameSource",'
        " params: {count: 100000, width: 32, height: 24, rate_hz: 50}}\n"
        "  filt: {type: depth_range, inputs: {frames: camera/frames}}\n"
        '  sink: {type: "depthcount:DepthCount", inputs: {frames: filt/frames}}\n'
    )
    out = tmp_path / "run"
    proc = spawn("run", str(graph), "--out", str(out))
    try:
        wait_for(lambda: len(counts(out)) > 20)
        yield name, out, proc
    finally:
        if proc.poll() is None:
            rvdslam("ctl", "camera", "stop", "--graph", name)
            try:
                proc.wait(timeout=60)
            except Exception:
                proc.kill()
                proc.wait()


def test_inspection_verbs_and_a_live_param_on_a_running_graph(live_run) -> None:
    name, out, proc = live_run
    g = ("--graph", name)

    res = rvdslam("topics", *g, timeout=60)
    assert res.returncode == 0, res.stderr
    rows = {line.split()[0]: line.split() for line in res.stdout.splitlines()[2:]}
    assert set(rows) == {"camera/frames", "filt/frames"}
    assert rows["filt/frames"][1] == "RGBDFrame" and rows["filt/frames"][-1] == "sink.frames"
    assert 20 < float(rows["camera/frames"][2]) < 80  # realtime at 50 Hz

    res = rvdslam("echo", "filt/frames", "--once", *g, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("--- filt/frames: RGBDFrame seq ")
    assert "depth: array 24x32 uint16 min 0 max 1000 nonzero 76" in res.stdout

    res = rvdslam("hz", "filt/frames", "--duration", "2.5", *g, timeout=60)
    assert res.returncode == 0, res.stderr
    rate = float(res.stdout.strip().splitlines()[-1].split("average rate: ")[1].split()[0])
    assert 20 < rate < 80

    res = rvdslam("param", "get", "filt.z_max", *g)
    assert res.returncode == 0 and res.stdout.strip() == "filt.z_max = 10.0", res.stderr
    for bad, why in (("-1", "greater than 0"), ("far", "valid number")):
        res = rvdslam("param", "set", "filt.z_max", bad, *g)
        assert res.returncode == 2 and why in res.stderr, res.stderr
    res = rvdslam("param", "set", "filt.keep_raw", "true", *g)
    assert res.returncode == 2 and "'keep_raw' is not live" in res.stderr
    assert "live params of DepthRange: z_min, z_max" in res.stderr
    res = rvdslam("param", "set", "filt.nope", "1", *g)
    assert res.returncode == 2 and "has no param 'nope'" in res.stderr

    before = len(counts(out))
    res = rvdslam("param", "set", "filt.z_min", "1.5", *g)
    assert res.returncode == 0, res.stderr
    assert "filt.z_min: 0.0 -> 1.5 (applied between messages)" in res.stdout
    wait_for(lambda: len(counts(out)) > before + 30)
    assert proc.poll() is None  # still running
    seen = counts(out)
    # after the set at most the pixel carrying the frame number is left (it reads 1.5 m and
    # more from frame 1500 on, which a slow machine reaches)
    change = next(i for i, (_, n) in enumerate(seen) if n <= 1)
    assert change >= before - 5  # nothing changed before the set...
    assert all(n >= 764 for _, n in seen[:change])  # 1 m everywhere, kept
    assert all(n <= 1 for _, n in seen[change:])  # ...and every frame after it has no depth
    assert rvdslam("param", "get", "filt.z_min", *g).stdout.strip() == "filt.z_min = 1.5"

    res = rvdslam("logs", "sink", *g)
    assert res.returncode == 0, res.stderr
    assert "INFO rvdslam.sink: first frame: 76" in res.stdout
    res = rvdslam("logs", "nobody", *g)
    assert res.returncode == 2 and "no log of node 'nobody'" in res.stderr
    assert "logs of: sink" in res.stderr

    res = rvdslam("ctl", "camera", "stop", *g)  # a graceful stop: the source ends its stream
    assert res.returncode == 0 and "camera: stop -> stopping (was running" in res.stdout
    assert proc.wait(timeout=60) == 0


def test_verbs_without_a_run_say_so(tmp_path: Path) -> None:
    name = f"absent-{uuid.uuid4().hex[:6]}"
    res = rvdslam("echo", "camera/frames", "--graph", name)
    assert res.returncode == 1 and f"no run matching {name!r} is active" in res.stderr
    res = rvdslam("echo", "camera", "--graph", name)
    assert res.returncode == 2 and "give one topic as NODE/PORT" in res.stderr
    res = rvdslam("param", "set", "box", "1", "--graph", name)
    assert res.returncode == 2 and "give NODE.PARAM" in res.stderr
    assert os.environ.get("PYTHONPATH")  # the run above found tests.nodes through it


def test_nodes_name_marks_the_live_params() -> None:
    from rvdslam.runtime.nodeinfo import describe

    text = describe("depth_range")
    assert "z_max        float = 10.0 [live]" in text and "keep_raw     bool = False  " in text
    assert "rvdslam param set NODE.PARAM VALUE" in text
    assert "[live]" not in describe("tsdf")
