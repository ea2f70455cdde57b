"""The chaser-ground link under a radio link's conditions, through Toxiproxy: 20 Mbit/s,
100 ms each way with jitter (stalls). Realtime: the chaser keeps its sensor rate, every pose
reaches the ground, frames to the ground are dropped and counted, the run ends normally.
Lossless: nothing is lost and the chaser's memory stays bounded."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rvdslam.runtime.bus import free_tcp_endpoint
from tests import toxiproxy
from tests.conftest import CLI, REPO, read_summary, spawn, write_graph

RATE = 30.0
W, H = 240, 180  # 216 KB a frame raw: 6.5 MB/s at 30 Hz against the radio's 2.5 MB/s


def graph(count: int, frames_mode: str) -> str:
    return f"""\
name: radio-{frames_mode}
mode: realtime
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser,
           params: {{count: {count}, width: {W}, height: {H}, rate_hz: {RATE}}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser,
           inputs: {{frames: {{from: cam/frames, mode: lossless}}}}}}
  traj:  {{type: trajectory_writer, machine: ground,
           inputs: {{poses: {{from: relay/poses, mode: lossless, queue: 64}}}}}}
  sink:  {{type: "tests.nodes:SlowSink", machine: ground, params: {{path: ground.json}},
           inputs: {{frames: {{from: relay/frames, mode: {frames_mode}, queue: 4}}}}}}
"""


@pytest.fixture(scope="module")
def proxy_server():
    """The radio proxy, and the ground behind it in a network namespace of its own where the
    test may make one (root): then the chaser can reach the ground only through the proxy.
    Without one all is on loopback, where the proxy is still the only route, as no shared
    memory is used across machines."""
    try:
        toxiproxy.server_binary()
    except toxiproxy.Unavailable as exc:
        pytest.skip(f"Toxiproxy is built with Go, which is not installed: {exc}")
    try:
        ns = toxiproxy.Namespace()
    except toxiproxy.Unavailable:
        ns = None
    tp = toxiproxy.Toxiproxy(ns)
    yield ns, tp
    tp.close()
    if ns is not None:
        ns.close()


def run_over_radio(tmp_path: Path, proxy_server, count: int, mode: str) -> dict:
    """The tests' graph over the radio link (20 Mbit/s, 100 ms each way, jitter)."""
    r = run_split(tmp_path, proxy_server, graph(count, mode), mode, radio=True)
    assert r["codes"] == {"ground": 0, "chaser": 0}, r["stderr"]
    return r


def run_split(
    tmp_path: Path,
    proxy_server,
    text: str,
    tag: str,
    radio: bool = False,
    during: Callable[[toxiproxy.Toxiproxy, list[str], dict[str, Path]], None] | None = None,
) -> dict:
    """Run graph `text` split over machines chaser and ground: the ground listens in its
    namespace; the chaser reaches it only through proxies `TAG-data` and `TAG-control`
    (`radio`: with the radio's toxics). `during(tp, proxies, outs)` runs while both run.
    Returns both summaries, exit codes, stderr and output folders."""
    ns, tp = proxy_server
    data, control = free_tcp_endpoint(), free_tcp_endpoint()  # ports free here, likely there
    via = {n: tp.proxy(f"{tag}-{n}", ep) for n, ep in (("data", data), ("control", control))}
    if radio:
        for name in via:
            toxiproxy.radio(tp, f"{tag}-{name}")
    g = write_graph(tmp_path, text)
    outs = {m: tmp_path / m for m in ("chaser", "ground")}
    common = ("run", str(g), "--wait", "60", "--quiet")
    ground = ("--listen", data, "--control-listen", control)
    chaser = ("--connect", via["data"], "--control-connect", via["control"])
    procs = {
        "ground": spawn_in(
            ns, *common, "--machine", "ground", "--out", str(outs["ground"]), *ground
        ),
        "chaser": spawn(*common, "--machine", "chaser", "--out", str(outs["chaser"]), *chaser),
    }
    try:
        if during is not None:
            during(tp, [f"{tag}-{n}" for n in via], outs)
        codes = {m: p.wait(timeout=180) for m, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    stderr = {m: p.stderr.read() for m, p in procs.items()}
    summaries = {m: read_summary(outs[m]) for m in outs}
    return summaries | {"outs": outs, "codes": codes, "stderr": stderr}


def spawn_in(ns: toxiproxy.Namespace | None, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*(ns.prefix if ns else []), *CLI, *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def pose_stamps(out: Path) -> np.ndarray:
    rows = [r for r in (out / "trajectory.txt").read_text().splitlines() if r[:1] != "#"]
    return np.array([float(r.split()[0]) for r in rows])


def test_realtime_keeps_the_rate_and_every_pose(tmp_path: Path, proxy_server) -> None:
    count = 150
    r = run_over_radio(tmp_path, proxy_server, count, "realtime")
    cam = r["chaser"]["nodes"]["cam"]
    assert cam["out"] == count and cam["rate_hz"] > 0.9 * RATE  # the sensor rate, kept
    assert np.allclose(pose_stamps(r["outs"]["ground"]), np.arange(count) / RATE, atol=1e-6)
    link = r["ground"]["nodes"]["sink"]["links"]["frames"]
    assert link["emitted"] == count
    # the radio carries about 12 of the 30 frames a second: 85-96 of 150 dropped on a quiet
    # machine, 43 in one CI run at load 7 (was > count // 3, which that run failed)
    assert link["dropped"] > count // 5
    assert link["received"] + link["dropped"] == count  # every frame arrived or was counted
    seen = json.loads((r["outs"]["ground"] / "ground.json").read_text())
    assert len(seen) == link["received"] and seen == sorted(seen)


def test_lossless_loses_nothing_with_bounded_memory(tmp_path: Path, proxy_server) -> None:
    count = 60  # 13 MB through 2.5 MB/s: about 5 s of back-pressure on the chaser
    r = run_over_radio(tmp_path, proxy_server, count, "lossless")
    seen = json.loads((r["outs"]["ground"] / "ground.json").read_text())
    assert seen == list(range(count))
    assert len(pose_stamps(r["outs"]["ground"])) == count
    mem = r["chaser"]["processes"]["main"]
    assert mem["rss_peak_mb"] - mem["rss_start_mb"] < 100  # bounded queues, not a backlog
