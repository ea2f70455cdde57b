"""README figure: the Rerun web viewer showing a real run's recording, shot in headless Chromium.

Runs the demo graph (the shipped scenario recording, box filter keeping the raw images,
Open3D RGB-D odometry - so the estimated and the ground-truth trajectories both show - TSDF
mapper, `rerun_viewer` in save mode with live telemetry) into a temporary run folder, serves
its `viewer.rrd` with `rerun --serve-web` on loopback ports, opens the web viewer in headless
Chromium (WebGL on SwiftShader) driven over the DevTools protocol on a pipe, waits until the
app has started and the picture stops changing (the software renderer takes minutes to
ingest the recording; the blueprint follows the newest data, so it ends on the last frame),
saves the screenshot and stops every process it started, by PID.

    python bench/figures_viewer.py [--rrd FILE] [--tracker NAME] [--out FILE]

Prints how long the page took to settle; exit 1 if it never settled (the picture may then
show a half-loaded recording).
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script
from bench.figures import REPO, figure  # noqa: E402

GRAPH = """\
name: viewer-demo
nodes:
  camera: {{type: tum_reader, params: {{path: recordings/scenario-arc}}}}
  box:
    type: box_filter
    inputs: {{frames: camera/frames}}
    params: {{v_max: 380, keep_raw: true}}
  tracker: {{type: {tracker}, inputs: {{frames: box/frames}}}}
  mapper: {{type: tsdf, inputs: {{frames: tracker/frames}}, params: {{mesh_every_frames: 10}}}}
  viewer:
    type: rerun_viewer
    inputs: {{frames: box/frames, poses: tracker/poses, mesh: mapper/mesh, status: "@telemetry"}}
"""
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=angle",  # WebGL 2 on the CPU: the web viewer's wgpu falls back to it
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
TOP_BAR_PX = 40  # the viewer's top bar shows a ticking "latency" label: left out of the check


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout:.0f} s")


def rerun_exe() -> str:
    """The `rerun` binary itself (the .venv/bin script is a Python wrapper around it)."""
    import rerun_cli  # installed with rerun-sdk

    exe = Path(rerun_cli.__file__).parent / "rerun"
    return (
        str(exe)
        if exe.is_file()
        else shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"
    )


def make_recording(tmp: Path, tracker: str) -> Path:
    """Run the demo graph; its viewer node saves `viewer.rrd` into the run folder."""
    graph = tmp / "viewer_demo.yaml"
    graph.write_text(GRAPH.format(tracker=tracker))
    out = tmp / "run"
    cmd = [sys.executable, "-m", "rvdslam.runtime.cli", "run", str(graph), "--out", str(out)]
    subprocess.run(cmd + ["--quiet"], cwd=REPO, check=True)
    return out / "viewer.rrd"


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (fds 3 and 4): no
    WebSocket client, no Playwright; messages are JSON separated by NUL bytes."""

    def __init__(self, exe: str, width: int, height: int, profile: Path) -> None:
        to_chrome, self._w = os.pipe()
        self._r, from_chrome = os.pipe()

        def fds() -> None:  # in the child: the protocol's fixed descriptors, inheritable
            a, b = os.dup(to_chrome), os.dup(from_chrome)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe"]
        self.proc = subprocess.Popen(
            [*args, f"--window-size={width},{height}", "about:blank"],
            preexec_fn=fds,
            close_fds=False,
            start_new_session=True,  # its helpers share its process group: stopped together
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_chrome)
        os.close(from_chrome)
        self._buf = b""
        self._id = 0
        self.session: str | None = None
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t["targetId"] for t in targets if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page, flatten=True)["sessionId"]
        self.call("Page.enable")
        metrics = {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}
        self.call("Emulation.setDeviceMetricsOverride", **metrics)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if self.session and not method.startswith(("Target.", "Browser.")):
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed its DevTools pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def started(self) -> bool:
        """Whether the web viewer app runs (its page sets `window._handle` once started)."""
        got = self.call("Runtime.evaluate", expression="window._handle !== undefined")
        return bool(got.get("result", {}).get("value"))

    def screenshot(self, clip: tuple[int, int, int, int] | None = None) -> bytes:
        params: dict[str, Any] = {"format": "png"}
        if clip:
            x, y, w, h = clip
            params["clip"] = {"x": x, "y": y, "width": w, "height": h, "scale": 1}
        return base64.b64decode(self.call("Page.captureScreenshot", **params)["data"])

    def close(self) -> None:
        stop(self.proc)
        os.close(self._w)
        os.close(self._r)


def stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop a process this script started, with the helpers in its own process group."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def shoot(args: argparse.Namespace, rrd: Path, tmp: Path) -> dict[str, float]:
    web, grpc = free_port(), free_port()
    server = subprocess.Popen(
        [rerun_exe(), "--serve-web", "--bind", "127.0.0.1"]
        + ["--web-viewer-port", str(web), "--port", str(grpc), str(rrd)],
        env={**os.environ, "CI": "1"},  # no analytics, no usage-data prompt
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    browser = None
    try:
        wait_port(web, 30)
        wait_port(grpc, 30)
        width, height = args.width, args.height
        browser = Chromium(args.chromium, width, height, tmp / "chromium-profile")
        source = f"rerun+http://127.0.0.1:{grpc}/proxy"
        page = f"http://127.0.0.1:{web}/?url={urllib.parse.quote(source, safe='')}"
        t0 = time.monotonic()
        browser.call("Page.navigate", url=page)
        view = (0, TOP_BAR_PX, width, height - TOP_BAR_PX)
        last, same = "", 0
        while time.monotonic() - t0 < args.wait:
            time.sleep(args.poll)
            if not browser.started():
                continue
            digest = hashlib.sha1(browser.screenshot(view)).hexdigest()
            same = same + 1 if digest == last else 0
            last = digest
            if same >= args.stable and time.monotonic() - t0 > args.min_wait:
                break
        settled = time.monotonic() - t0
        png = browser.screenshot()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(png)
        return {"settled_s": settled, "stable": float(same >= args.stable), "kb": len(png) / 1e3}
    finally:
        if browser is not None:
            browser.close()
        stop(server)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rrd", type=Path, help="recording to show (default: run the demo graph)")
    p.add_argument("--tracker", default="rgbd_odometry", help="tracker node of the demo graph")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "figures" / "viewer.png")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--width", type=int, default=1600)
    p.add_argument("--height", type=int, default=1000)
    p.add_argument("--wait", type=float, default=480.0, help="longest wait for the page [s]")
    p.add_argument("--min-wait", type=float, default=20.0, help="shortest wait [s]")
    p.add_argument("--poll", type=float, default=4.0, help="time between checks [s]")
    p.add_argument("--stable", type=int, default=3, help="unchanged checks that mean done")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="rvdslam-viewer-fig-") as tmp_name:
        tmp = Path(tmp_name)
        rrd = args.rrd or make_recording(tmp, args.tracker)
        got = shoot(args, rrd, tmp)
    figure("viewer_screenshot_settled", got["settled_s"], "s")
    figure("viewer_screenshot_stable", got["stable"], "bool")
    figure("viewer_screenshot_size", got["kb"], "kB")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0 if got["stable"] else 1


if __name__ == "__main__":
    sys.exit(main())
