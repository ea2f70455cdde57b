"""Mutual TLS and access control between machines: outsiders without a certificate, with one of
another CA, or with a machine's certificate used for another machine's topics can neither read,
publish nor control; the graph runs normally for its own machines over `tls/`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from rvdslam.nodes.lib.messages import Pose, RGBDFrame
from rvdslam.runtime import keys, security
from rvdslam.runtime.bus import free_tcp_endpoint, open_session
from rvdslam.runtime.codec import encode
from tests.conftest import read_summary, rvdslam, spawn, write_graph

COUNT, RATE = 600, 60.0


def _tls() -> str:
    return free_tcp_endpoint().replace("tcp/", "tls/")


@pytest.fixture(scope="module")
def cas(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The run's CA (via the CLI) and another CA with certificates of the same names."""
    ours, other = tmp_path_factory.mktemp("ours") / "certs", tmp_path_factory.mktemp("x") / "certs"
    assert rvdslam("certs", "init", str(ours), timeout=60).returncode == 0
    res = rvdslam("certs", "issue", str(ours), "chaser", timeout=60)
    assert res.returncode == 0 and "chaser.pem" in res.stdout, res.stderr
    assert (ours / "chaser.key").stat().st_mode & 0o777 == 0o600
    for name in ("ground", security.OPERATOR):
        security.issue(ours, name)
    security.init_ca(other)
    for name in ("chaser", "ground", security.OPERATOR):
        security.issue(other, name)
    return {"ours": ours, "other": other}


def _what_reaches(session: zenoh.Session, run: str) -> list[str]:
    """What an outsider got: samples of chaser-internal and ground-bound topics, replies."""
    got: list[str] = []
    subs = [
        session.declare_subscriber(
            keys.data(run, n, p),
            lambda s: got.append(str(s.key_expr)),
            allowed_origin=zenoh.Locality.REMOTE,  # not its own forgeries below
        )
        for n, p in (("cam", "frames"), ("relay", "poses"))
    ]
    for pattern in (keys.run_info("*"), keys.ctl(run, "cam")):
        got += [
            str(r.ok.key_expr) for r in session.get(pattern, payload="pause", timeout=1.5) if r.ok
        ]
    frame = RGBDFrame(seq=0, stamp=0.0, depth=np.zeros((24, 32), np.uint16))
    session.put(keys.data(run, "cam", "frames"), encode(frame, {"lseq": 10**6}))
    session.put(keys.data(run, "relay", "poses"), encode(Pose(seq=9, stamp=99.0), {"lseq": 10**6}))
    time.sleep(1.0)
    for s in subs:
        s.undeclare()
    return got


def secure_graph(eps: dict[str, tuple[str, str]]) -> str:
    """Chaser: camera and a pose per frame; ground (a process group of its own): the writer."""
    return f"""\
name: secure
mode: realtime
machines:
  chaser: {{listen: "{eps["chaser"][0]}", control: "{eps["chaser"][1]}"}}
  ground: {{listen: "{eps["ground"][0]}", control: "{eps["ground"][1]}"}}
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser,
           params: {{count: {COUNT}, width: 32, height: 24, rate_hz: {RATE}}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser,
           inputs: {{frames: {{from: cam/frames, mode: lossless}}}}}}
  traj:  {{type: trajectory_writer, machine: ground, process: writer,
           inputs: {{poses: {{from: relay/poses, mode: lossless, queue: 64}}}}}}
"""


def test_only_the_graphs_machines_and_operators_get_through(tmp_path: Path, cas) -> None:
    eps = {m: (_tls(), _tls()) for m in ("chaser", "ground")}
    g = write_graph(tmp_path, secure_graph(eps))
    res = rvdslam("check", str(g), "--show-acl", "--machine", "ground", timeout=60)
    acl = json.loads(res.stdout[res.stdout.index("{") :])["ground"]
    assert acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == {"ground", "chaser", "operators"}
    puts = [r for r in acl["rules"] if r["id"] == "chaser-puts"]
    assert puts[0]["key_exprs"] == ["rvdslam/*/relay/poses"]  # not cam/frames, not relay/frames

    outs = {m: tmp_path / m for m in eps}
    procs = {
        m: spawn("run", str(g), "--machine", m, "--certs", str(cas["ours"]), "--out", str(outs[m]))
        for m in ("ground", "chaser")
    }
    every = [e for pair in eps.values() for e in pair]
    try:
        operator = open_session([], every, security=security.tls_config(cas["ours"], "operator"))
        run = _wait_for_run(operator)
        # the operator may control: status of a chaser node, answered and naming the run
        reply = _ask(operator, keys.ctl(run, "cam"))
        assert (reply["run"], reply["node"]) == (run, "cam")
        operator.close()
        outsiders = {
            "no certificate": open_session([], [e.replace("tls/", "tcp/") for e in every] + every),
            "another CA": open_session(
                [], every, security=security.tls_config(cas["other"], "operator")
            ),
            "ground's certificate on the chaser": open_session(
                [], list(eps["chaser"]), security=security.tls_config(cas["ours"], "ground")
            ),
        }
        for who, session in outsiders.items():
            got = _what_reaches(session, run)
            session.close()
            if who.startswith("ground's"):
                # what the ground is for (its feed, who is who) but nothing of the chaser's own,
                # and no command: machines do not control each other, operators do
                assert keys.data(run, "relay", "poses") in got, got
                assert not [k for k in got if "/cam/" in k or "@ctl" in k], got
            else:
                assert got == [], who
        codes = {m: p.wait(timeout=120) for m, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert codes == {"ground": 0, "chaser": 0}, {m: p.stderr.read() for m, p in procs.items()}
    rows = [r for r in (outs["ground"] / "trajectory.txt").read_text().splitlines() if r[:1] != "#"]
    stamps = np.array([float(r.split()[0]) for r in rows])
    assert stamps.shape == (COUNT,) and np.allclose(stamps, np.arange(COUNT) / RATE, atol=1e-6)
    ground, chaser = read_summary(outs["ground"]), read_summary(outs["chaser"])
    # the access control stopped them before the inputs' own screening ever saw them
    assert ground["nodes"]["traj"]["links"]["poses"]["rejected"] == {}
    assert chaser["nodes"]["relay"]["links"]["frames"]["rejected"] == {}
    assert chaser["nodes"]["cam"]["state"] == "stopped"  # never paused by an outsider


def _ask(session: zenoh.Session, key: str, timeout: float = 60.0) -> dict:
    """The first reply to a `status` query on `key`, asking again until one comes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for r in session.get(key, payload="status", timeout=1.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_string())
        time.sleep(0.1)
    raise AssertionError(f"no reply on {key}")


def _wait_for_run(session: zenoh.Session, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for r in session.get(keys.run_info("*"), timeout=1.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_string())["run"]
        time.sleep(0.1)
    raise AssertionError("the secure run never answered its operator")


def test_plain_tcp_off_loopback_is_flagged() -> None:
    assert security.plain_off_loopback(
        ["tcp/0.0.0.0:7447", "tcp/127.0.0.1:1", "tls/192.0.2.1:2", "tcp/[::1]:3", "tcp/h:4"]
    ) == ["tcp/0.0.0.0:7447", "tcp/h:4"]
