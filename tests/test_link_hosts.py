"""A hosts file is all a deployment needs: each machine's endpoints and its TLS files. A split
run over `tls/` with nothing else, in real processes; a hosts file that cannot work is refused
before anything runs (exit 2), naming the file, line, machine and what to do."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rvdslam.runtime import security
from rvdslam.runtime.bus import free_tcp_endpoint
from rvdslam.runtime.cli import main
from tests.conftest import read_summary, spawn, write_graph

COUNT = 40
GRAPH = f"""\
name: hosted
mode: realtime
nodes:
  cam:   {{type: "tests.nodes:FrameSource", machine: chaser,
           params: {{count: {COUNT}, width: 32, height: 24, rate_hz: 40}}}}
  relay: {{type: "tests.nodes:Relay", machine: chaser,
           inputs: {{frames: {{from: cam/frames, mode: lossless}}}}}}
  traj:  {{type: trajectory_writer, machine: ground,
           inputs: {{poses: {{from: relay/poses, mode: lossless}}}}}}
"""


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("deploy") / "certs"
    security.init_ca(folder)
    for name in ("chaser", "ground"):
        security.issue(folder, name)
    return folder


def hosts_file(folder: Path, chaser: str = "", ground: str = "") -> Path:
    """Both machines on loopback over TLS, each naming its files relative to the hosts file."""
    eps = {m: [free_tcp_endpoint().replace("tcp/", "tls/") for _ in range(2)] for m in "cg"}
    path = folder / "hosts.yaml"
    path.write_text(f"""\
chaser: {{listen: "{eps["c"][0]}", control: "{eps["c"][1]}",
          ca: certs/ca.pem, cert: certs/chaser.pem, key: certs/chaser.key{chaser}}}
ground: {{listen: "{eps["g"][0]}", control: "{eps["g"][1]}",
          ca: certs/ca.pem, cert: certs/ground.pem, key: certs/ground.key{ground}}}
""")
    return path


def test_a_split_run_over_tls_from_the_hosts_file_alone(tmp_path: Path, certs: Path) -> None:
    hosts = hosts_file(certs.parent)
    g = write_graph(tmp_path, GRAPH)
    outs = {m: tmp_path / m for m in ("chaser", "ground")}
    procs = {
        m: spawn(
            "run",
            str(g),
            "--machine",
            m,
            "--hosts",
            str(hosts),
            "--out",
            str(outs[m]),
            "--wait",
            "60",
            "--quiet",
        )  # fmt: skip
        for m in outs
    }
    try:
        codes = {m: p.wait(timeout=120) for m, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert codes == {"chaser": 0, "ground": 0}, {m: p.stderr.read() for m, p in procs.items()}
    rows = (outs["ground"] / "trajectory.txt").read_text().splitlines()
    stamps = [float(r.split()[0]) for r in rows if r[:1] != "#"]
    assert np.allclose(stamps, np.arange(COUNT) / 40)
    assert read_summary(outs["ground"])["nodes"]["traj"]["links"]["poses"]["received"] == COUNT


@pytest.mark.parametrize(
    ("pattern", "repl", "fragments"),
    [
        ("certs/chaser.pem", "certs/ground.pem", ["a certificate for ground, not for 'chaser'"]),
        ("chaser.key", "nokey.key", ["nokey.key: its key is missing", "named for 'chaser' in"]),
        (
            "chaser.key",
            "chaser.key, certs: x",
            ["hosts.yaml:2: machine 'chaser': certs: unknown key"],
        ),
        ('listen: "[^"]+"', 'listen: "tls/nowhere"', ["malformed endpoint 'tls/nowhere'"]),
    ],
)
def test_a_hosts_file_that_cannot_work_is_refused(
    tmp_path: Path, certs: Path, capsys, pattern: str, repl: str, fragments: list[str]
) -> None:
    hosts = hosts_file(certs.parent)
    hosts.write_text(re.sub(pattern, repl, hosts.read_text(), count=1))  # the chaser's entry
    g = write_graph(tmp_path, GRAPH)
    code = main(["run", str(g), "--machine", "chaser", "--hosts", str(hosts), "--quiet",
                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert code == 2
    err = " ".join(capsys.readouterr().err.split())  # rich wraps long lines
    for fragment in fragments:
        assert fragment in err, err


def test_half_given_certificates_are_refused(tmp_path: Path, certs: Path, capsys) -> None:
    hosts = certs.parent / "half.yaml"
    hosts.write_text('chaser: {listen: "tls/127.0.0.1:7447", cert: certs/chaser.pem}\n')
    g = write_graph(tmp_path, GRAPH)
    code = main(["run", str(g), "--machine", "chaser", "--hosts", str(hosts), "--quiet",
                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "half.yaml:1: machine 'chaser': give ca, cert and key together (only cert)" in err
