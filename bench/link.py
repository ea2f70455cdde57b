"""The chaser-ground link: bytes per second per link with and without compression, and a split
run through a radio link (Toxiproxy: 20 Mbit/s, 100 ms each way with jitter) in realtime and
lossless mode and with a 10 s outage, the ground in a network namespace of its own.

Compression: the 60 frames of recordings/scenario-arc (512x424, the reference scenario),
encoded as on the wire (`runtime.codec`) under each `compress:` option (codec, JPEG quality,
PNG level, depth-only), at the Kinect's 15 Hz. Radio: the tests' graph
(`tests/test_link_radio.py`: 240x180 frames at 30 Hz, a pose per frame).

    python -m bench.link [--no-radio]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench.figures import REPO, figure
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.codec import Compression, encode
from tests import test_link_outage as outage
from tests import toxiproxy
from tests.test_link_radio import RATE, run_over_radio, run_split

RECORDING = REPO / "recordings" / "scenario-arc"
KINECT_HZ = 15.0
RADIO_BPS = 20e6 / 8


def frames() -> list[RGBDFrame]:
    depth = sorted((RECORDING / "depth").glob("*.png"))
    rgb = sorted((RECORDING / "rgb").glob("*.png"))
    return [
        RGBDFrame(
            seq=i,
            stamp=i / KINECT_HZ,
            depth=cv2.imread(str(d), cv2.IMREAD_UNCHANGED),
            color=cv2.imread(str(c))[..., ::-1].copy(),
        )
        for i, (d, c) in enumerate(zip(depth, rgb, strict=True))
    ]


# the link options of a graph's `compress:`, as `rvdslam check` reads them
OPTIONS = {
    "raw": Compression(),
    "png": Compression("png"),
    "png level 9": Compression("png", level=9),
    "jpeg q90 (depth png)": Compression("jpeg", quality=90),
    "jpeg q50 (depth png)": Compression("jpeg", quality=50),
    "depth-only raw": Compression(depth_only=True),
    "depth-only png": Compression("png", depth_only=True),
}


def compression() -> None:
    """Bytes per second of the frames link under each option, and the CPU time to encode."""
    fs = frames()
    raw = None
    for label, option in OPTIONS.items():
        cpu = time.process_time()
        size = float(np.mean([len(encode(f, {"lseq": f.seq}, option)) for f in fs]))
        cpu_ms = (time.process_time() - cpu) / len(fs) * 1e3
        raw = raw or size
        rate = size * KINECT_HZ
        fits = "fits" if rate < RADIO_BPS else "too much"
        figure(
            f"link frames {label} at {KINECT_HZ:g} Hz",
            rate / 1e6,
            "MB/s",
            ratio=size / raw,
            peer="raw",
            goal=f"radio {RADIO_BPS / 1e6:.1f} MB/s: {fits}; encode {cpu_ms:.1f} ms CPU a frame",
        )


def radio_runs(ns: toxiproxy.Namespace | None, tp: toxiproxy.Toxiproxy) -> None:
    """Realtime and lossless frames over the radio link."""
    for mode, count in (("realtime", 150), ("lossless", 60)):
        with tempfile.TemporaryDirectory() as tmp:
            r = run_over_radio(Path(tmp), (ns, tp), count, mode)
        cam = r["chaser"]["nodes"]["cam"]
        link = r["ground"]["nodes"]["sink"]["links"]["frames"]
        poses = r["ground"]["nodes"]["traj"]["links"]["poses"]
        mem = r["chaser"]["processes"]["main"]
        figure(f"radio {mode}: chaser sensor rate", cam["rate_hz"], "Hz", goal=f"{RATE:g}")
        figure(f"radio {mode}: poses at the ground", poses["received"], "of", goal=str(count))
        figure(f"radio {mode}: frames at the ground", link["received"], "of", goal=str(count))
        figure(f"radio {mode}: frames dropped, counted", link["dropped"], "frames")
        figure(
            f"radio {mode}: chaser memory growth",
            mem["rss_peak_mb"] - mem["rss_start_mb"],
            "MB",
        )


def outage_run(ns: toxiproxy.Namespace | None, tp: toxiproxy.Toxiproxy, silent: bool) -> None:
    """The radio link down for 10 s in a 20 s run (`tests/test_link_outage.py`'s graph): cut,
    or `silent` (connections held open, every byte dropped)."""
    count = int(20 * outage.RATE)
    with tempfile.TemporaryDirectory() as tmp:
        r = run_split(
            Path(tmp),
            (ns, tp),
            outage.graph(count, 20),
            f"bench-outage-{int(silent)}",
            radio=True,
            during=outage.outage(outage.OUTAGE_S, silent),
        )
    codes = r["codes"]
    cam = r["chaser"]["nodes"]["cam"]
    poses = r["ground"]["nodes"]["traj"]["links"]["poses"]
    frames = r["ground"]["nodes"]["sink"]["links"]["frames"]
    kept = r["chaser"]["nodes"]["relay"]["backlog"]["poses"]
    mem = r["chaser"]["processes"]["main"]
    label = f"{'silent' if silent else 'cut'} {outage.OUTAGE_S:g} s (radio)"
    figure(f"{label}: exit code chaser", codes["chaser"], "", goal="0")
    figure(f"{label}: exit code ground", codes["ground"], "", goal="0")
    figure(f"{label}: chaser sensor rate", cam["rate_hz"], "Hz", goal=f"{outage.RATE:g}")
    figure(f"{label}: poses at the ground", poses["received"], "of", goal=str(count))
    figure(f"{label}: frames dropped, counted", frames["dropped"], "of", goal=str(count))
    figure(f"{label}: poses held for the link", kept["held"], "poses")
    figure(f"{label}: backlog peak", kept["peak_kept_bytes"] / 1e3, "KB", goal="< 64 MB bound")
    figure(f"{label}: chaser memory growth", mem["rss_peak_mb"] - mem["rss_start_mb"], "MB")


def radio() -> None:
    try:
        toxiproxy.server_binary()
    except toxiproxy.Unavailable as exc:
        print(f"radio link: skipped ({exc})")
        return
    try:
        ns: toxiproxy.Namespace | None = toxiproxy.Namespace()
    except toxiproxy.Unavailable:
        ns = None  # all on loopback: the proxy is still the only route
    tp = toxiproxy.Toxiproxy(ns)
    try:
        radio_runs(ns, tp)
        for silent in (False, True):
            outage_run(ns, tp, silent)
    finally:
        tp.close()
        if ns is not None:
            ns.close()


def main(argv: list[str] | None = None) -> int:
    compression()
    if "--no-radio" not in (sys.argv[1:] if argv is None else argv):
        radio()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
