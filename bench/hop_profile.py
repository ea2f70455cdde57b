"""Where one cross-process hop of a 1,085,440-byte frame at 30 Hz spends its time.

The producer (a process of its own) and the consumer stamp each frame with `time.time()` (one
clock for both processes of a host) at: send start, slot taken, doorbell rung, Zenoh put
returned (producer), Zenoh callback entered, queued for the node, and the node's thread holding
the message (consumer). Medians and p99 of each step, from `python -m bench.hop_profile
[--messages N] [--loan] [--direct]` (`--loan`: the producer fills a loaned slot, so no slot is
taken in `send`; `--direct`: the consumer's thread waits in its doorbell, `runtime.doorbell`,
so there is no callback to time and, once rung, no Zenoh put).

The timers are wrappers put around the runtime's methods here, in this bench only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from bench.figures import REPO, figure
from rvdslam.runtime import keys, shm
from rvdslam.runtime.bus import Inlet, InletGroup, free_tcp_endpoint, open_session
from rvdslam.runtime.screen import ANY

PRODUCER = r"""
import json, os, sys, time, numpy as np
from rvdslam.runtime import bus, doorbell, shm
from rvdslam.runtime.bus import Outlet, open_session
from rvdslam.nodes.lib.messages import RGBDFrame
endpoint, key, n, loan = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
stamps = {}
cur = {}
def wrap(cls, name, label):
    inner = getattr(cls, name)
    def timed(*a, **k):
        out = inner(*a, **k)
        cur[label] = time.time()
        return out
    setattr(cls, name, timed)
wrap(shm.SlotWriter, "_take", "taken")
wrap(shm._Ring, "write", "written")
wrap(Outlet, "_put", "put")
wrap(doorbell.Ringers, "ring", "rung")
s = open_session([], [endpoint])
out = Outlet(s, key)
while not (out.matched() and out.slots and out.slots._readers):
    time.sleep(0.01)
time.sleep(0.3)
frame = RGBDFrame(depth=np.ones((424, 512), np.uint16), color=np.ones((424, 512, 3), np.uint8))
for i in range(n):
    if loan:
        a = out.loan(depth=((424, 512), np.uint16), color=((424, 512, 3), np.uint8))
        a["depth"][:], a["color"][:] = 1, 1
        msg = RGBDFrame(seq=i, depth=a.pop("depth"), color=a.pop("color"))
    else:
        msg = frame.replace(seq=i)
    cur.clear()
    cur["send"] = time.time()
    out.send(msg, time.time())
    cur["sent"] = time.time()
    stamps[i] = dict(cur)
    del msg
    time.sleep(1 / 30)
out.send_eos()
time.sleep(0.5)
print(json.dumps(stamps), flush=True)
out.close()
s.close()
"""

STEPS = (
    ("send", "taken", "producer: send start -> slot taken (copy only)"),
    ("send", "written", "producer: send start -> arrays in the slot"),
    ("written", "rung", "producer: in the slot -> doorbell rung"),
    ("written", "put", "producer: in the slot -> Zenoh put returned"),
    ("send", "callback", "send start -> consumer callback entered"),
    ("put", "callback", "put returned -> callback entered"),
    ("callback", "queued", "callback: entered -> queued for the node"),
    ("queued", "woke", "node thread: queued -> holding the message"),
    ("send", "woke", "whole hop: send start -> node holds it"),
)


def consume(key: str, ep: str, n: int, loan: bool, direct: bool) -> tuple[dict, dict]:
    """Consumer stamps per frame and the producer's, from one run of `n` frames."""
    session = open_session([ep], [])
    group = InletGroup()
    inlet = Inlet(session, key, "lossless", 4, group.wake, direct=direct)
    inlet.screen.expect(ANY)
    group.inlets["frames"] = inlet
    mine: dict[int, dict[str, float]] = {}
    if not direct:
        _time_callback(session, inlet, key, mine)
    proc = subprocess.Popen(
        [sys.executable, "-c", PRODUCER, ep, key, str(n), "1" if loan else "0"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    while (item := group.next(5.0)) is not None:
        mine.setdefault(item[1].msg.seq, {})["woke"] = time.time()
        del item
    theirs = json.loads(proc.communicate()[0].splitlines()[-1])
    group.close()
    session.close()
    return mine, {int(k): v for k, v in theirs.items()}


def _time_callback(session, inlet: Inlet, key: str, mine: dict) -> None:
    """Stamp entry into the Zenoh callback and the queueing of each message."""
    entered: list[float] = []
    inner_on, inner_deliver = inlet._on_sample, inlet.deliver

    def on_sample(sample):  # the wrappers of this bench: entry and exit of Zenoh's callback
        entered.append(time.time())
        inner_on(sample)

    def deliver(msg, meta):
        row = mine.setdefault(msg.seq, {})
        row["callback"] = entered.pop()
        row["queued"] = time.time()  # appended and notified just after this
        inner_deliver(msg, meta)

    inlet._on_sample, inlet.deliver = on_sample, deliver
    if inlet._sub is not None:  # the subscriber calls the bound method it was given: re-declare
        inlet._sub.undeclare()
        inlet._sub = session.declare_subscriber(
            key, __import__("zenoh").handlers.Callback(on_sample, indirect=False)
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--messages", type=int, default=300)
    ap.add_argument("--loan", action="store_true", help="the producer fills a loaned slot")
    ap.add_argument("--direct", action="store_true", help="the consumer waits in its doorbell")
    args = ap.parse_args()
    if not shm.available():
        sys.exit("no /dev/shm on this host")
    print(f"# load average {os.getloadavg()[0]:.2f}", flush=True)
    ep = free_tcp_endpoint()
    key = keys.data("bench", "profile", "frames")
    mine, theirs = consume(key, ep, args.messages, args.loan, args.direct)
    rows = [{**theirs[i], **mine[i]} for i in sorted(mine) if i in theirs and i >= 10]
    for a, b, label in STEPS:
        ms = np.array([r[b] - r[a] for r in rows if a in r and b in r]) * 1000
        if len(ms):
            figure(f"{label} p50", float(np.percentile(ms, 50)), "ms")
            figure(f"{label} p99", float(np.percentile(ms, 99)), "ms")


if __name__ == "__main__":
    threading.current_thread().name = "profile"
    main()
