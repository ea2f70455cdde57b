"""Link options in the graph file (`outage_s`, `keep_last`, `compress`): what `check` accepts, and the clear error,
with the file line, of what it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.cli import main
from rvdslam.runtime.codec import Compression, decode, encode
from rvdslam.runtime.graph import load_graph
from rvdslam.runtime.graph_schema import parse_compression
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


def smooth_frame() -> RGBDFrame:
    """A 512x424 frame with smooth colour and depth, as camera images mostly are."""
    v, u = np.mgrid[0:424, 0:512]
    color = np.stack([u / 2, v / 1.7, (u + v) / 3.7], axis=2).astype(np.uint8)
    depth = (800 + u + 2 * v).astype(np.uint16)
    return RGBDFrame(depth=depth, color=color, raw_color=color.copy(), fx=365.0)


def size_and_decoded(frame: RGBDFrame, **options) -> tuple[int, RGBDFrame]:
    payload = encode(frame, compression=Compression(**options))
    decoded, _ = decode(payload)
    assert isinstance(decoded, RGBDFrame)
    np.testing.assert_array_equal(decoded.depth, frame.depth)  # depth is always exact
    return len(payload), decoded


def test_jpeg_quality_and_png_level_trade_bytes() -> None:
    frame = smooth_frame()
    low, coarse = size_and_decoded(frame, codec="jpeg", quality=30)
    high, fine = size_and_decoded(frame, codec="jpeg", quality=95)
    assert low < high
    error = [np.abs(d.color.astype(int) - frame.color).mean() for d in (coarse, fine)]
    assert error[1] < error[0]
    fast, a = size_and_decoded(frame, codec="png", level=0)
    small, b = size_and_decoded(frame, codec="png", level=9)
    assert small < fast
    np.testing.assert_array_equal(a.color, frame.color)  # PNG is lossless at any level
    np.testing.assert_array_equal(b.color, frame.color)


def test_depth_only_leaves_the_colour_out() -> None:
    frame = smooth_frame()
    raw, _ = size_and_decoded(frame)
    size, decoded = size_and_decoded(frame, depth_only=True)
    assert decoded.color is None and decoded.raw_color is None and decoded.fx == 365.0
    assert size < raw * 0.3  # 217 KB of depth left of 868 KB
    packed, decoded = size_and_decoded(frame, codec="png", depth_only=True)
    assert decoded.color is None and packed < size


def test_compress_options_are_read_and_written_back(tmp_path: Path) -> None:
    options = "{codec: jpeg, quality: 70, depth_only: true}"
    path = write(tmp_path)
    path.write_text(path.read_text().replace("cam/frames}", f"cam/frames}}, compress: {options}"))
    relay = load_graph(path).nodes["relay"]
    assert relay.compress["frames"] == Compression("jpeg", 70, 1, True)
    written = load_graph(path).to_dict()["nodes"]["relay"]["compress"]["frames"]
    assert parse_compression(written) == Compression("jpeg", 70, 1, True)


@pytest.mark.parametrize(
    ("compress", "fragments"),
    [
        ("{codec: png, quality: 50}", ["relay.compress", "quality is for codec: jpeg, not png"]),
        ("{codec: jpeg, quality: 0}", ["quality: input should be greater than or equal to 1"]),
        ("{codec: webp}", ["unknown compression 'webp'", "none, png, jpeg"]),
        ("{frames: {codec: jpeg, qualty: 5}}", ["relay.compress.frames", "key 'qualty'"]),
        ("{frame: png}", ["compress names unknown output 'frame'", "outputs: frames, poses"]),
        ("{level: 12}", ["level: input should be less than or equal to 9, got 12"]),
    ],
)
def test_bad_compress_is_refused(tmp_path: Path, capsys, compress, fragments) -> None:
    path = write(tmp_path)
    path.write_text(path.read_text().replace("cam/frames}", f"cam/frames}}, compress: {compress}"))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    for fragment in ["links.yaml:4", *fragments]:
        assert fragment in err, err
