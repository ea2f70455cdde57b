"""Transport: hop latency and throughput of RGB-D frames over the Zenoh bus, in one process and
across processes, against dora-rs on the same frames in the same run (`bench/dora_peer.py`),
and the runtime's overhead against calling the same nodes in a plain loop.

Across processes rvdslam's frames travel in shared memory (`runtime.shm`), the source filling
a slot it was lent (`Outlet.loan`, no copy on send) and its thread ringing the consumer's
doorbell with the descriptor, where the consumer's thread waits (a direct inlet,
`runtime.doorbell`). In the same run: the runtime with the descriptor through Zenoh's FIFO
instead (`zenoh`: no doorbell), with its consumer's Zenoh callback handing
each frame over (`callback`), with `send` copying the frame into a slot (`copy`), with shared
memory left out (`bytes`: the whole payload through Zenoh), and raw Zenoh: a bytes put of the
same frame, its callback copying the payload out (zenoh-python has no buffer view), no codec,
no screen and no hand-off to a node's thread. CPU time of both processes while streaming is
reported per frame (dora-rs: its source, sink and daemon), and for rvdslam and raw Zenoh the
voluntary context switches of both processes per frame, and rvdslam's per thread (each a
thread woken: on a quiet machine the wake-ups of idle cores, not the work, are most of a hop).

Producer and consumer are fresh processes for every run, as dora-rs's source and sink are. The
30 Hz runs go in `--rounds` rounds, each in another order of the paths; every round's p50, p99
and CPU are printed, then the median of the rounds, the rounds in which rvdslam is ahead of
dora-rs, and p50/p99 of all rounds' frames pooled.

    python -m bench.transport [--messages N] [--rounds R] [--no-peer]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench.figures import REPO, figure
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime import keys
from rvdslam.runtime.bus import Inlet, InletGroup, Outlet, free_tcp_endpoint, open_session
from rvdslam.runtime.screen import ANY

H, W = 424, 512  # one Kinect v2 RGB-D frame: depth uint16 + colour RGB = 1,085,440 bytes
PUBLISHER = r"""
import json, resource, sys, time, numpy as np, zenoh
from rvdslam.runtime.bus import Outlet, open_session
from rvdslam.nodes.lib.messages import RGBDFrame
endpoint, key, n, period = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
# rvdslam (the source fills a loaned slot) | zenoh (the same, no doorbell) | callback (the
# same, the consumer's Zenoh callback hands it to its thread) | copy (send copies the frame
# into a slot) | bytes (no slots) | raw
payload = sys.argv[5]
s = open_session([], [endpoint], slots=payload != "bytes")
out = Outlet(s, key)
BLOCK = zenoh.CongestionControl.BLOCK
pub = s.declare_publisher(key, congestion_control=BLOCK) if payload == "raw" else out
while not pub.matching_status.matching if payload == "raw" else not out.matched():
    time.sleep(0.01)
time.sleep(0.2)
frame = RGBDFrame(depth=np.ones((424, 512), np.uint16), color=np.ones((424, 512, 3), np.uint8))
raw = bytes(frame.depth.nbytes + frame.color.nbytes)
from bench.transport import switches_by_thread, thread_counts
cpu, switches = time.process_time(), resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw
threads = thread_counts()
for i in range(n):
    if payload == "raw":
        pub.put(raw, attachment=json.dumps([i, time.time()]).encode())
    elif payload in ("rvdslam", "zenoh", "callback"):  # as a camera driver: made in the loan
        a = out.loan(depth=((424, 512), np.uint16), color=((424, 512, 3), np.uint8))
        a["depth"][:], a["color"][:] = 1, 1
        out.send(RGBDFrame(seq=i, depth=a.pop("depth"), color=a.pop("color")), time.time())
    else:
        out.send(frame.replace(seq=i), time.time())
    if period:
        time.sleep(period)
cpu = time.process_time() - cpu
switches = resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw - switches
threads = switches_by_thread(threads)
if payload == "raw":
    pub.put(b"", attachment=b"[-1, 0]")
else:
    out.send_eos()
time.sleep(0.5)
print(json.dumps({
    "slots": out.slots.stats if payload != "raw" and out.slots is not None else {},
    "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "cpu_s": cpu, "switches": switches, "threads": threads,
}), flush=True)
s.close()
"""


def frame() -> RGBDFrame:
    return RGBDFrame(depth=np.ones((H, W), np.uint16), color=np.ones((H, W, 3), np.uint8))


def receive_all(group: InletGroup, delay: float = 0.0) -> tuple[list[float], list[int], float]:
    """Latencies (receive - send) and sequence numbers of everything until end of stream, taken
    as a node's thread takes them (`InletGroup.next`)."""
    lat: list[float] = []
    seqs: list[int] = []
    t0 = t1 = None
    while True:
        taken = group.next(0.5)
        if taken is None:
            if group.all_drained:
                break
            continue
        item = taken[1]
        now = time.time()
        t0, t1 = t0 or now, now
        lat.append(now - item.meta["sent"])
        seqs.append(item.msg.seq)
        del item, taken  # a node lets go of its message: the slot goes back
        if delay:
            time.sleep(delay)
    return lat, seqs, (t1 - t0) if t0 else 0.0


def raw_receive(session: zenoh.Session, key: str) -> tuple[Any, threading.Event, list, list]:
    """A bare Zenoh subscriber: the latency is taken in its callback, after the copy out."""
    done, lat, seqs = threading.Event(), [], []

    def on_sample(sample: zenoh.Sample) -> None:
        i, sent = json.loads(sample.attachment.to_bytes())
        if i < 0:
            done.set()
            return
        sample.payload.to_bytes()  # what every consumer must do: the API has no buffer view
        lat.append(time.time() - sent)
        seqs.append(i)

    sub = session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
    return sub, done, lat, seqs


def hop(
    cross_process: bool, n: int, period: float, delay: float = 0.0, payload: str = "rvdslam"
) -> dict:
    """`n` frames at `period` s to a consumer that sleeps `delay` s per frame (lossless);
    across processes `payload` "rvdslam" has the source fill loaned slots ("zenoh": and the
    descriptors go through Zenoh's FIFO, not the consumer's doorbell; "callback": and the
    consumer's Zenoh callback hand them to its thread, not a direct inlet), "copy" has `send`
    copy the frame into a slot, "raw" is bare Zenoh instead of the runtime's outlet/inlet,
    "bytes" the runtime without its shared-memory slots."""
    key = keys.data("bench", "pub", f"frames{int(cross_process)}{period}{delay}{payload}")
    if cross_process:
        return _hop_remote(key, n, period, delay, payload)
    session = open_session([], [])
    group = InletGroup()
    inlet = group.inlets["frames"] = Inlet(session, key, "lossless", 4, group.wake)
    out = Outlet(session, key)
    f = frame()

    def send() -> None:
        for i in range(n):
            out.send(f.replace(seq=i), time.time())
            if period:
                time.sleep(period)
        out.send_eos()

    t = threading.Thread(target=send)
    t.start()
    lat, seqs, span = receive_all(group, delay)
    t.join()
    inlet.close()
    session.close()
    return {"lat": lat, "seqs": seqs, "span": span}


CONSUMER = "import sys; from bench.transport import consume; consume(sys.argv[1:])"


def _hop_remote(key: str, n: int, period: float, delay: float, payload: str) -> dict:
    """Producer and consumer each in a fresh process of their own, as dora-rs's source and
    sink are (the bench's own threads and the runs before stay out of the hop); CPU time of
    both while streaming."""
    ep = free_tcp_endpoint()
    budget = n * max(period, delay) + 60
    con = subprocess.Popen(
        [sys.executable, "-c", CONSUMER, ep, key, str(delay), payload],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    pub = None
    try:
        ready = con.stdout.readline().strip() if con.stdout is not None else ""
        if ready != "ready":
            raise RuntimeError(f"the consumer process did not start ({payload}): {ready!r}")
        args = [ep, key, str(n), str(period), payload]
        pub = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, *args], cwd=REPO, stdout=subprocess.PIPE, text=True
        )
        theirs = json.loads(pub.communicate(timeout=budget)[0].splitlines()[-1])
        mine = json.loads(con.communicate(timeout=budget)[0].splitlines()[-1])
    finally:  # a hung end never outlives the bench
        for proc in (pub, con):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    threads = {f"consumer {k}": v for k, v in mine["threads"].items()}
    threads.update({f"producer {k}": v for k, v in theirs["threads"].items()})
    return {
        "lat": mine["lat"],
        "seqs": mine["seqs"],
        "span": mine["span"],
        "cpu_s": mine["cpu_s"] + theirs["cpu_s"],  # both processes while streaming
        "switches": mine["switches"] + theirs["switches"],  # threads that slept: wake-ups
        "threads": threads,  # the same per thread (Zenoh names its own: rx-0, tx-0, ...)
        "rss_mb": mine["rss_mb"],
        "producer_rss_mb": theirs["rss_mb"],
        "slots": theirs["slots"],  # what went in shared memory
    }


def consume(argv: list[str]) -> None:
    """The consumer process of `_hop_remote` (argv: endpoint, key, delay, payload): says
    "ready" once subscribed, then prints its figures as one JSON line."""
    ep, key, delay, payload = argv[0], argv[1], float(argv[2]), argv[3]
    session = open_session([ep], [], slots=payload != "bytes")
    group = InletGroup()
    if payload == "raw":
        sub, done, lat, seqs = raw_receive(session, key)
    else:  # as the executor makes the only input of a node fed from another process
        direct, bell = payload != "callback", payload != "zenoh"
        inlet = Inlet(session, key, "lossless", 4, group.wake, direct=direct, doorbell=bell)
        inlet.screen.expect(ANY)  # the publisher is a bare script, not a run's process
        group.inlets["frames"] = inlet
    cpu, switches = time.process_time(), resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw
    threads = thread_counts()
    print("ready", flush=True)
    if payload == "raw":
        done.wait()
        sub.undeclare()
        span = float("nan")
    else:
        lat, seqs, span = receive_all(group, delay)
        inlet.close()
    out = {
        "lat": lat,
        "seqs": seqs,
        "span": span,
        "cpu_s": time.process_time() - cpu,
        "switches": resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw - switches,
        "threads": switches_by_thread(threads),
        "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # peak
    }
    print(json.dumps(out), flush=True)
    session.close()


def thread_counts() -> dict[str, int]:
    """Voluntary context switches of each thread of this process, by "name:tid"."""
    counts = {}
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):  # a thread that just ended
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            for line in Path(f"/proc/self/task/{tid}/status").read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches:"):
                    counts[f"{name}:{tid}"] = int(line.split()[1])
    return counts


def switches_by_thread(before: dict[str, int]) -> dict[str, int]:
    """Voluntary context switches since `before` (`thread_counts`), summed by thread name."""
    by_name: dict[str, int] = {}
    for key, count in thread_counts().items():
        name = key.rsplit(":", 1)[0]
        by_name[name] = by_name.get(name, 0) + count - before.get(key, 0)
    return by_name


def _lost_and_disorder(seqs: list[int], n: int) -> tuple[int, int]:
    """Frames that never arrived, and arrivals that went back in sequence."""
    back = sum(1 for a, b in zip(seqs, seqs[1:], strict=False) if b <= a)
    return n - len(set(seqs)), back


PATHS = ("rvdslam", "zenoh", "callback", "copy", "bytes", "raw", "dora")
LABELS = {
    "rvdslam": "rvdslam",
    "zenoh": "  rvdslam, no doorbell (Zenoh's FIFO)",
    "callback": "  rvdslam, callback + hand-off",
    "copy": "  rvdslam, send copies into a slot",
    "bytes": "  rvdslam without shm slots (bytes)",
    "raw": "  raw Zenoh, same frames and rate",
    "dora": "  dora-rs 1.1 same frames",
}


def compare(n: int, rounds: int, warmup: int = 10) -> None:
    """rvdslam and dora-rs on the same frames, in one run: latency, throughput, losses, memory."""
    from bench import dora_peer

    slow = 500
    ours = hop(True, slow, period=0.0, delay=0.02)
    peer = dora_peer.run(slow, period=0.0, delay=0.02, queue=slow)  # its lossless setting
    lost = [_lost_and_disorder(r["seqs"], slow)[0] for r in (ours, peer)]
    figure("slow consumer (20 ms/frame), frames kept", slow - lost[0], f"of {slow}")
    figure("  dora-rs frames kept", slow - lost[1], f"of {slow}")
    figure("slow consumer: consumer peak RSS", ours["rss_mb"], "MB")
    figure("slow consumer: producer peak RSS", ours["producer_rss_mb"], "MB")
    figure("  dora-rs sink peak RSS", peer["rss_mb"], "MB")
    figure("  dora-rs daemon (dora run) peak RSS", peer["daemon_rss_mb"], "MB")
    _report_paced(_paced(n, warmup, rounds))
    ours, peer = hop(True, 4 * n, period=0.0), dora_peer.run(4 * n, period=0.0)
    gb = [4 * n * (dora_peer.FRAME_BYTES) / r["span"] / 1e9 for r in (ours, peer)]
    figure("throughput, 2 processes", gb[0], "GB/s", gb[0] / gb[1], "dora-rs")
    figure("  dora-rs throughput", gb[1], "GB/s")
    for name, res in (("rvdslam", ours), ("dora-rs", peer)):
        lost, back = _lost_and_disorder(res["seqs"], 4 * n)
        figure(f"  {name}: flooded frames lost / out of order", lost, "frames", goal="0")
        figure(f"  {name}: arrivals out of order", back, "")


def _paced(n: int, warmup: int, rounds: int) -> dict[str, list[dict]]:
    """30 Hz hops of every path, `rounds` times; each round in another order (it starts one
    path later), so that neither a change of load nor the path before favours one. Per path
    and round: latencies in ms after the warm-up, CPU and wake-ups per frame."""
    from bench import dora_peer

    runs: dict[str, list[dict]] = {r: [] for r in PATHS}
    for k in range(rounds):
        for r in PATHS[k % len(PATHS) :] + PATHS[: k % len(PATHS)]:
            res = dora_peer.run(n, 1 / 30) if r == "dora" else hop(True, n, 1 / 30, payload=r)
            runs[r].append(
                {
                    "lat": [x * 1000 for x in res["lat"][warmup:]],
                    "cpu_ms": res["cpu_s"] / n * 1000,
                    "wakeups": res.get("switches", float("nan")) / n,
                    "threads": {t: c / n for t, c in res.get("threads", {}).items()},
                    "in_slots": res.get("slots", {}).get("in_slots", 0),
                    "frames": n,
                }
            )
    return runs


def _report_paced(runs: dict[str, list[dict]]) -> None:
    """Each round's p50, p99 and CPU per frame of every path, then over all rounds: the
    median of the rounds' figures, and the rounds in which rvdslam is ahead of dora-rs."""
    rounds = len(runs["rvdslam"])
    stats = {
        "p50": lambda r: float(np.percentile(r["lat"], 50)),
        "p99": lambda r: float(np.percentile(r["lat"], 99)),
        "cpu": lambda r: r["cpu_ms"],
    }
    per = {s: {p: [f(r) for r in runs[p]] for p in PATHS} for s, f in stats.items()}
    for s in stats:
        for k in range(rounds):
            row = " ".join(f"{p} {per[s][p][k]:.3f}" for p in PATHS)
            print(f"# round {k + 1} {s} (ms): {row}", flush=True)
    goals = {"p50": "<= 1.0 ms", "p99": "<= 3 ms", "cpu": None}
    names = {"p50": "hop 1,085,440 B at 30 Hz, 2 processes, p50", "cpu": "CPU per 30 Hz frame"}
    names["p99"] = names["p50"].replace("p50", "p99")
    for s in stats:
        a, b = (float(np.median(per[s][p])) for p in ("rvdslam", "dora"))
        ahead = sum(x < y for x, y in zip(per[s]["rvdslam"], per[s]["dora"], strict=True))
        figure(f"{names[s]}, median of rounds", a, "ms", b / a, "dora-rs", goals[s])
        figure(f"  {s}: rounds rvdslam ahead of dora-rs", ahead, f"of {rounds}")
        rung = sum(x < y for x, y in zip(per[s]["rvdslam"], per[s]["zenoh"], strict=True))
        figure(f"  {s}: rounds the doorbell ahead of Zenoh's FIFO", rung, f"of {rounds}")
        for p in PATHS[1:]:
            figure(f"{LABELS[p]}, {s}, median of rounds", float(np.median(per[s][p])), "ms")
        pooled = {p: [x for r in runs[p] for x in r["lat"]] for p in ("rvdslam", "dora")}
        if s != "cpu":  # every frame of every round
            q = int(s[1:])
            a, b = (float(np.percentile(pooled[p], q)) for p in ("rvdslam", "dora"))
            figure(f"  {s}, all rounds' frames pooled", a, "ms", b / a, "dora-rs")
    in_slots = sum(r["in_slots"] for r in runs["rvdslam"])
    frames = sum(r["frames"] for r in runs["rvdslam"])
    figure("  rvdslam: 30 Hz frames that went in shm slots", in_slots, f"of {frames}")
    for p in ("rvdslam", "zenoh", "callback", "raw"):
        # threads that went to sleep and were woken: on an idle machine each costs a wake-up
        wakeups = float(np.mean([r["wakeups"] for r in runs[p]]))
        figure(f"  voluntary context switches per 30 Hz frame, {p}", wakeups, "")
    for t in sorted(runs["rvdslam"][0]["threads"]):
        per_frame = float(np.mean([r["threads"].get(t, 0.0) for r in runs["rvdslam"]]))
        if per_frame >= 0.05:
            figure(f"    rvdslam {t}", per_frame, "a frame")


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
    ap.add_argument("--messages", type=int, default=300, help="frames per measurement")
    ap.add_argument("--no-peer", action="store_true", help="skip dora-rs (installs on first use)")
    ap.add_argument("--frames", type=int, default=600, help="frames for the overhead measurement")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved 30 Hz rounds of each path")
    args = ap.parse_args()
    res = hop(False, args.messages // 2, period=1 / 30)
    ms = np.array(res["lat"]) * 1000
    figure("hop 1,085,440 B at 30 Hz, one process, p50", float(np.percentile(ms, 50)), "ms")
    figure("hop 1,085,440 B at 30 Hz, one process, p99", float(np.percentile(ms, 99)), "ms")
    if args.no_peer:
        res = hop(True, args.messages // 2, period=1 / 30)
        ms = np.array(res["lat"]) * 1000
        figure("hop 1,085,440 B at 30 Hz, 2 processes, p50", float(np.percentile(ms, 50)), "ms")
        figure("hop 1,085,440 B at 30 Hz, 2 processes, p99", float(np.percentile(ms, 99)), "ms")
    else:
        compare(args.messages // 2, args.rounds)
    overhead(args.frames)


if __name__ == "__main__":
    main()
