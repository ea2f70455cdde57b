"""Runs are scoped: `ctl`/`status` address exactly one run, the state folder is private, and
machines running different resolved graphs refuse each other."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import pytest

from rvdslam.runtime import active
from rvdslam.runtime.bus import free_tcp_endpoint
from rvdslam.runtime.control import RunChoiceError, open_run, send_command
from rvdslam.runtime.keys import NameRefused
from rvdslam.runtime.telemetry import collect
from tests.conftest import rvdslam, spawn, write_graph

TWIN = """\
name: twin
nodes:
  cam: {type: "tests.nodes:FrameSource", params: {count: 100000, width: 32, height: 24}}
  sink: {type: "tests.nodes:SlowSink", inputs: {frames: cam/frames}, params: {delay_s: 0.01}}
"""


def _wait_runs(n: int, timeout: float = 60.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        runs = sorted({e["run"] for e in active.entries()})
        if len(runs) >= n:
            return runs
        time.sleep(0.1)
    raise AssertionError(f"{n} runs did not appear in {active.state_dir()}")


def test_ctl_reaches_only_the_run_addressed(tmp_path: Path, private_state: Path) -> None:
    g = write_graph(tmp_path, TWIN)
    procs = [spawn("run", str(g), "--out", str(tmp_path / f"r{i}"), "--quiet") for i in (1, 2)]
    try:
        a, b = _wait_runs(2)
        # several match: an error that lists them, nothing sent
        res = rvdslam("ctl", "cam", "pause", timeout=60)
        assert res.returncode == 2 and a in res.stderr and b in res.stderr, res.stderr
        with pytest.raises(RunChoiceError, match=f"2 runs match on this host: {a} .*; {b} "):
            open_run("twin")
        res = rvdslam("ctl", "*", "pause", "--run", a, timeout=60)
        assert res.returncode == 2 and "wildcards" in res.stderr
        with pytest.raises(NameRefused, match="wildcards"):
            open_run("twin-*")
        # the one addressed, and only it, is paused; the reply names run and node
        res = rvdslam("ctl", "cam", "pause", "--run", a, timeout=60)
        assert res.returncode == 0 and res.stdout.strip() == f"{a}/cam: pause -> paused"
        for run, state in ((a, "paused"), (b, "running")):
            session, chosen = open_run(run)
            try:
                (reply,) = send_command("cam", "status", run=chosen, session=session)
                assert (reply["run"], reply["node"], reply["state"]) == (run, "cam", state)
                statuses = collect(session, chosen, seconds=1.5)
                assert {s["run"] for s in statuses.values()} == {run}
                assert set(statuses) == {"cam", "sink"}
                send_command("cam", "stop", run=chosen, session=session)
            finally:
                session.close()
        assert [p.wait(timeout=60) for p in procs] == [0, 0]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    # the state folder was the test's private XDG_RUNTIME_DIR, and it is empty again
    assert active.state_dir() == private_state / "rvdslam"
    assert active.state_dir().stat().st_mode & 0o777 == 0o700
    assert active.entries() == []


def test_foreign_and_symlinked_entries_are_ignored(private_state: Path) -> None:
    folder = active.state_dir()
    me = active.register({"run": "mine-1", "graph": "mine", "control": []})
    assert me.stat().st_mode & 0o777 == 0o600
    planted = folder / "1.json"  # pid 1 is alive: only the owner check can reject it
    planted.write_text(json.dumps({"pid": 1, "run": "planted", "control": ["tcp/10.0.0.1:1"]}))
    os.chown(planted, 12345, 12345)
    (folder / "2.json").symlink_to(me)
    try:
        assert [e["run"] for e in active.entries()] == ["mine-1"]
    finally:
        active.unregister()


def test_unsafe_state_folders_are_not_used(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    open_xdg = tmp_path / "xdg"
    open_xdg.mkdir(mode=0o777)
    open_xdg.chmod(0o777)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(open_xdg))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert active.state_dir() == tmp_path / f"rvdslam-{os.getuid()}"  # not the open folder
    foreign = tmp_path / f"rvdslam-{os.getuid()}"
    foreign.rmdir()
    foreign.mkdir(mode=0o700)
    os.chown(foreign, 12345, 12345)
    with pytest.raises(active.StateDirError, match="not a private folder of this user"):
        active.state_dir()


def test_machines_with_different_params_refuse_each_other(tmp_path: Path) -> None:
    eps = [free_tcp_endpoint() for _ in range(4)]
    g = write_graph(
        tmp_path,
        f"""\
name: split-set
machines:
  chaser: {{listen: "{eps[0]}", control: "{eps[1]}"}}
  ground: {{listen: "{eps[2]}", control: "{eps[3]}"}}
nodes:
  cam:  {{type: "tests.nodes:FrameSource", machine: chaser, params: {{count: 50, width: 32}}}}
  sink: {{type: "tests.nodes:SlowSink", machine: ground, inputs: {{frames: cam/frames}}}}
""",
    )
    common = ("run", str(g), "--wait", "60", "--quiet")
    ground = spawn(*common, "--machine", "ground", "--out", str(tmp_path / "g"))
    chaser = spawn(
        *common, "--machine", "chaser", "--out", str(tmp_path / "c"), "--set", "cam.count=60"
    )
    try:
        codes = [p.wait(timeout=120) for p in (chaser, ground)]
        errs = [p.stderr.read() for p in (chaser, ground)]
    finally:
        for p in (chaser, ground):
            if p.poll() is None:
                p.kill()
    assert codes == [2, 2], errs
    assert "cam.count: 60 here, 50 there" in errs[0]
    assert "cam.count: 50 here, 60 there" in errs[1]
    summary = json.loads((tmp_path / "g" / "summary.json").read_text())
    assert summary["nodes"]["sink"]["in"] == 0  # refused before anything flowed
