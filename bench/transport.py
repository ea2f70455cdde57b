"""Transport: hop latency and throughput of 1 MB frames over the Zenoh bus, in one process and
across processes, and the runtime's overhead against calling the same nodes in a plain loop.

    python bench/transport.py [--messages N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.figures import REPO, figure
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.bus import Inlet, Outlet, data_key, free_tcp_endpoint, open_session

MB = 2**20
PUBLISHER = r"""
import sys, time, numpy as np
from rvdslam.runtime.bus import Outlet, open_session
from rvdslam.nodes.lib.messages import RGBDFrame
endpoint, key, n, period = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
s = open_session([], [endpoint])
out = Outlet(s, key)
while not out.matched():
    time.sleep(0.01)
time.sleep(0.2)
frame = RGBDFrame(depth=np.ones((512, 1024), np.uint16))  # 1 MiB
for i in range(n):
    out.send(frame.replace(seq=i), time.time())
    if period:
        time.sleep(period)
out.send_eos()
time.sleep(0.5)
s.close()
"""


def receive_all(inlet: Inlet, group_wake: threading.Condition, n: int) -> tuple[list[float], float]:
    """Latencies (receive - send) of `n` messages and the time to take them all."""
    lat = []
    t0 = None
    while True:
        with group_wake:
            item = inlet.pop()
            if item is None:
                if inlet.eos:
                    break
                group_wake.wait(0.5)
                continue
        now = time.time()
        t0 = t0 or now
        lat.append(now - item.meta["sent"])
    return lat, (time.time() - t0) if t0 else 0.0


def hop(cross_process: bool, n: int, period: float) -> tuple[list[float], float]:
    wake = threading.Condition()
    key = data_key("bench", "pub", f"frames{int(cross_process)}{period}")
    if cross_process:
        ep = free_tcp_endpoint()
        session = open_session([ep], [])
        inlet = Inlet(session, key, "lossless", 4, wake)
        pub = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, ep, key, str(n), str(period)], cwd=REPO
        )
        lat, span = receive_all(inlet, wake, n)
        pub.wait()
    else:
        session = open_session([], [])
        inlet = Inlet(session, key, "lossless", 4, wake)
        out = Outlet(session, key)
        frame = RGBDFrame(depth=np.ones((512, 1024), np.uint16))

        def send() -> None:
            for i in range(n):
                out.send(frame.replace(seq=i), time.time())
                if period:
                    time.sleep(period)
            out.send_eos()

        t = threading.Thread(target=send)
        t.start()
        lat, span = receive_all(inlet, wake, n)
        t.join()
    inlet.close()
    session.close()
    return lat, span


def overhead(frames: int) -> None:
    """The same three nodes through the runtime and in a plain loop, on 512x424 RGB-D frames."""
    from tests.nodes import FrameSource, Relay, SlowSink

    with tempfile.TemporaryDirectory() as tmp:
        from rvdslam.runtime.node import NodeContext

        ctx = NodeContext(out_dir=Path(tmp))
        src, relay, sink = (
            FrameSource(count=frames, context=ctx),
            Relay(context=ctx),
            SlowSink(context=ctx),
        )
        t = time.perf_counter()
        for emitted in src.generate():
            for _, frame in emitted.items():
                out = relay.process("frames", frame)
                sink.process("frames", out["frames"])
        sink.finish()
        loop_s = time.perf_counter() - t
        graph = Path(tmp) / "g.yaml"
        graph.write_text(f"""\
name: overhead
nodes:
  cam: {{type: "tests.nodes:FrameSource", params: {{count: {frames}}}}}
  relay: {{type: "tests.nodes:Relay", inputs: {{frames: cam/frames}}}}
  sink: {{type: "tests.nodes:SlowSink", inputs: {{frames: relay/frames}}}}
""")
        out_dir = Path(tmp) / "run"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "rvdslam.runtime.cli",
                "run",
                str(graph),
                "--out",
                str(out_dir),
                "--quiet",
            ],
            cwd=REPO,
            check=True,
        )
        summary = json.loads((out_dir / "summary.json").read_text())
        nodes = summary["nodes"]
        span = nodes["sink"]["last_at"] - nodes["cam"]["first_at"]  # streaming, not start-up
    per_frame_ms = (span - loop_s) / frames * 1000
    figure("runtime: plain loop, 3 nodes", frames / loop_s, "Hz")
    figure(
        "runtime: through Zenoh, 3 nodes (2 hops)",
        frames / span,
        "Hz",
        ratio=loop_s / span,
        peer="plain loop",
    )
    figure("runtime: overhead per frame", per_frame_ms, "ms")
    figure(
        "runtime: overhead share of a 30 Hz frame",
        per_frame_ms / (1000 / 30) * 100,
        "%",
        goal="<= 5 %",
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--messages", type=int, default=300, help="1 MiB messages per measurement")
    ap.add_argument("--frames", type=int, default=600, help="frames for the overhead measurement")
    args = ap.parse_args()
    for cross, label in ((False, "one process"), (True, "two processes")):
        lat, _ = hop(cross, args.messages // 2, period=1 / 100)  # paced: latency without queueing
        ms = np.array(lat) * 1000
        figure(
            f"hop latency 1 MiB, {label}, p50",
            float(np.percentile(ms, 50)),
            "ms",
            goal="<= 2 ms" if cross else None,
        )
        figure(f"hop latency 1 MiB, {label}, p99", float(np.percentile(ms, 99)), "ms")
        _, span = hop(cross, args.messages, period=0.0)  # flood: throughput
        figure(f"throughput 1 MiB, {label}", args.messages * MB / span / 1e9, "GB/s")
    overhead(args.frames)


if __name__ == "__main__":
    main()
