"""Toxiproxy for radio-link tests and benches: a TCP proxy whose toxics add latency, cap the
bandwidth, stall or cut the link. The server is built from source by `.ci/toxiproxy.sh`
(idempotent); its HTTP API is driven with the standard library."""

from __future__ import annotations

import json
import os
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any

from rvdslam.runtime.bus import free_tcp_endpoint

REPO = Path(__file__).resolve().parents[1]
NO_GO = 3  # the script's exit code when Go is absent


class Unavailable(RuntimeError):
    """Toxiproxy cannot be built here (no Go)."""


def server_binary() -> Path:
    res = subprocess.run(
        ["bash", str(REPO / ".ci" / "toxiproxy.sh")], capture_output=True, text=True, timeout=600
    )
    if res.returncode == NO_GO:
        raise Unavailable(res.stderr.strip())
    if res.returncode != 0:
        raise RuntimeError(f".ci/toxiproxy.sh failed: {res.stderr[-2000:]}")
    return Path(res.stdout.strip().splitlines()[-1])


class Namespace:
    """A network namespace reached from this one only over a veth pair (10.201.N.1 here,
    10.201.N.2 there): what listens on its loopback cannot be reached from outside at all."""

    def __init__(self) -> None:
        n = os.getpid() % 250 + 1
        self.name, self.here, self.there = (
            f"rvd-radio-{os.getpid()}",
            f"10.201.{n}.1",
            f"10.201.{n}.2",
        )
        a, b = f"rva{os.getpid()}"[:15], f"rvb{os.getpid()}"[:15]
        steps = [
            ["ip", "netns", "add", self.name],
            ["ip", "link", "add", a, "type", "veth", "peer", "name", b],
            ["ip", "link", "set", b, "netns", self.name],
            ["ip", "addr", "add", f"{self.here}/30", "dev", a],
            ["ip", "link", "set", a, "up"],
            [*self.prefix, "ip", "addr", "add", f"{self.there}/30", "dev", b],
            [*self.prefix, "ip", "link", "set", b, "up"],
            [*self.prefix, "ip", "link", "set", "lo", "up"],
        ]
        for step in steps:
            res = subprocess.run(step, capture_output=True, text=True)
            if res.returncode != 0:
                self.close()
                raise Unavailable(f"{' '.join(step)}: {res.stderr.strip()} (needs root)")

    @property
    def prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.name]

    def close(self) -> None:
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)  # and its veth


class Toxiproxy:
    """A Toxiproxy server of our own (in `ns`, if given, on its veth address); `close()`."""

    def __init__(self, ns: Namespace | None = None) -> None:
        port = int(free_tcp_endpoint().rsplit(":", 1)[1])
        self.host = ns.there if ns else "127.0.0.1"
        self.api = f"http://{self.host}:{port}"
        self._proc = subprocess.Popen(
            [
                *(ns.prefix if ns else []),
                str(server_binary()),
                "-host",
                self.host,
                "-port",
                str(port),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 20
        while True:
            try:
                self._call("GET", "/version")
                break
            except OSError:
                if time.monotonic() > deadline or self._proc.poll() is not None:
                    self.close()
                    raise RuntimeError("toxiproxy server did not start") from None
                time.sleep(0.1)

    def _call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.api + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=10) as resp:
            text = resp.read()
        return json.loads(text) if text else None

    def proxy(self, name: str, upstream: str) -> str:
        """A proxy to `upstream` (a `tcp/HOST:PORT` endpoint); returns its own endpoint."""
        listen = f"{self.host}:{free_tcp_endpoint().rsplit(':', 1)[1]}"
        self._call(
            "POST",
            "/proxies",
            {"name": name, "listen": listen, "upstream": upstream.removeprefix("tcp/")},
        )
        return f"tcp/{listen}"

    def toxic(self, proxy: str, kind: str, stream: str = "upstream", **attributes: Any) -> None:
        """Add a toxic: latency (latency, jitter ms), bandwidth (rate KB/s), timeout, ..."""
        self._call(
            "POST",
            f"/proxies/{proxy}/toxics",
            {"name": f"{kind}_{stream}", "type": kind, "stream": stream, "attributes": attributes},
        )

    def remove_toxic(self, proxy: str, kind: str, stream: str = "upstream") -> None:
        """Take off a toxic that `toxic` added."""
        self._call("DELETE", f"/proxies/{proxy}/toxics/{kind}_{stream}")

    def enable(self, proxy: str, enabled: bool) -> None:
        """Take the link down (every connection cut, none accepted) or bring it back."""
        self._call("POST", f"/proxies/{proxy}", {"enabled": enabled})

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            self._proc.wait(timeout=10)


def radio(tp: Toxiproxy, proxy: str, rate_kbps: int = 2500, delay_ms: int = 100) -> None:
    """The radio link: `rate_kbps` KB/s (2500: 20 Mbit/s) and `delay_ms` each way, with jitter
    of a quarter of it for stalls. Bandwidth comes first: Toxiproxy's latency toxic queues up
    to 1024 chunks, so behind it the proxy itself would absorb a whole backlog (32 MB in a run
    of ours) instead of pushing back on the sender as a radio does."""
    for stream in ("upstream", "downstream"):
        tp.toxic(proxy, "bandwidth", stream, rate=rate_kbps)
        tp.toxic(proxy, "latency", stream, latency=delay_ms, jitter=delay_ms // 4)
