"""dora-rs as the transport bench's peer: the same 1,085,440-byte RGB-D frames through its
`dora run`, a Python source and a Python sink, measured the way `bench/transport.py` measures
rvdslam (latency at a paced rate, throughput flooded, losses and order, slow-consumer memory).

dora lives in its own virtual environment (`bench/build/dora-venv`, `dora-rs` and `dora-rs-cli`
from the package registry), made on first use, so it never mixes with rvdslam's dependencies.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from bench.figures import REPO

VENV = REPO / "bench" / "build" / "dora-venv"
DORA_VERSION = "1.1.0"
FRAME_BYTES = 424 * 512 * 2 + 424 * 512 * 3  # depth uint16 + colour RGB: 1,085,440

SOURCE = r"""
import json, sys, time, numpy as np, pyarrow as pa
from dora import Node
n, period, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
node = Node()
frame = np.ones(FRAME_BYTES, np.uint8)
time.sleep(1.0)  # let the sink subscribe
cpu = time.process_time()
for i in range(n):
    node.send_output("frame", pa.array(frame), {"seq": i, "sent": time.time()})
    if period:
        time.sleep(period)
json.dump({"cpu_s": time.process_time() - cpu}, open(out, "w"))
""".replace("FRAME_BYTES", str(FRAME_BYTES))

SINK = r"""
import json, resource, sys, time
from dora import Node
out, delay = sys.argv[1], float(sys.argv[2])
lat, seqs, sizes = [], [], set()
t0 = t1 = cpu0 = None
for ev in Node():
    if ev["type"] == "INPUT":
        now = time.time()
        cpu0 = cpu0 or time.process_time()
        t0 = t0 or now
        t1 = now
        lat.append(now - ev["metadata"]["sent"])
        seqs.append(ev["metadata"]["seq"])
        sizes.add(len(ev["value"]))
        if delay:
            time.sleep(delay)
    elif ev["type"] == "STOP":
        break
json.dump({"lat": lat, "seqs": seqs, "span": (t1 - t0) if t0 else 0.0, "sizes": sorted(sizes),
           "t0": t0, "t1": t1, "cpu_s": time.process_time() - (cpu0 or 0.0),
           "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}, open(out, "w"))
"""

FLOW = """\
nodes:
  - id: source
    path: source.py
    args: "{n} {period} {source_out}"
    outputs: [frame]
  - id: sink
    path: sink.py
    args: "{out} {delay}"
    inputs:
      frame:
        source: source/frame
        queue_size: {queue}
"""


def ensure_dora() -> Path:
    """The `dora` CLI of the bench's own virtual environment, installed on first use."""
    dora = VENV / "bin" / "dora"
    if not dora.exists():
        print(f"# installing dora-rs {DORA_VERSION} into {VENV} (first run only)", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        pip = [str(VENV / "bin" / "python"), "-m", "pip", "install", "--quiet"]
        subprocess.run(
            [*pip, f"dora-rs=={DORA_VERSION}", f"dora-rs-cli=={DORA_VERSION}", "numpy"],
            check=True,
        )
    return dora


def _peak_rss_mb(
    proc: psutil.Process, stop: threading.Event, peak: dict[str, float], cpu: list
) -> None:
    """Poll the peak RSS of `dora run` and its daemon threads (the sink reports its own), and
    its CPU time as (wall time, CPU s) samples."""
    while not stop.is_set():
        try:
            peak["daemon"] = max(peak.get("daemon", 0.0), proc.memory_info().rss / 2**20)
            times = proc.cpu_times()
        except psutil.Error:
            return
        cpu.append((time.time(), times.user + times.system))
        time.sleep(0.05)


def _cpu_between(samples: list, t0: float, t1: float) -> float:
    """CPU seconds of the daemon between wall times t0 and t1, from its samples."""
    if not samples or t0 is None or t1 is None:
        return float("nan")
    wall, cpu = np.array(samples).T
    return float(np.interp(t1, wall, cpu) - np.interp(t0, wall, cpu))


def run(n: int, period: float, delay: float = 0.0, queue: int = 10) -> dict:
    """One dataflow: `n` frames at `period` s into a sink that sleeps `delay` s per frame.

    Returns the sink's latencies, sequence numbers and span, its peak RSS and the peak RSS
    of the `dora run` process (daemon and coordinator in one) in MB, and `cpu_s`: CPU time of
    source, sink and daemon while streaming.
    """
    dora = ensure_dora()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "source.py").write_text(SOURCE)
        (d / "sink.py").write_text(SINK)
        out, source_out = d / "out.json", d / "source.json"
        flow = FLOW.format(
            n=n, period=period, out=out, delay=delay, queue=queue, source_out=source_out
        )
        (d / "flow.yml").write_text(flow)
        budget = n * max(period, delay) + 30
        env = {"PATH": f"{VENV / 'bin'}:/usr/bin:/bin", "HOME": tmp}
        proc = subprocess.Popen(
            [str(dora), "run", "flow.yml", "--stop-after", f"{budget:.0f}s"],
            cwd=d,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        stop, peak, cpu = threading.Event(), {}, []
        watcher = threading.Thread(
            target=_peak_rss_mb, args=(psutil.Process(proc.pid), stop, peak, cpu)
        )
        watcher.start()
        proc.wait(timeout=budget + 30)
        stop.set()
        watcher.join()
        result = json.loads(out.read_text())
        result["daemon_rss_mb"] = peak.get("daemon", float("nan"))
        # source, sink and daemon while streaming (the daemon's from its samples)
        source_cpu = json.loads(source_out.read_text())["cpu_s"] if source_out.exists() else 0
        daemon_cpu = _cpu_between(cpu, result.get("t0"), result.get("t1"))
        result["cpu_s"] = result.get("cpu_s", float("nan")) + source_cpu + daemon_cpu
        return result
