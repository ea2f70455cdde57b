"""`rvdslam devices` in a real process: every kind reported, missing backends named."""

from __future__ import annotations

import json

from rvdslam.nodes.commands import devices
from rvdslam.nodes.drivers import backends
from tests.conftest import rvdslam


def test_devices_reports_every_kind_and_each_missing_backend():
    r = rvdslam("devices", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(r.stdout)
    assert set(report) == {"realsense", "kinect2", "azure_kinect"}
    assert "devices" in report["realsense"]  # pyrealsense2 is a dev dependency
    for kind, message in backends.missing().items():
        assert report[kind] == {"missing": message}
        assert "install" in message or "build" in message


def test_asking_for_a_missing_backend_is_a_usage_error(capsys):
    missing = backends.missing()
    if not missing:
        return  # every backend is installed here: nothing to refuse
    kind = next(iter(missing))
    assert devices.main(["--kind", kind]) == 2
    assert f"{kind}: backend missing" in capsys.readouterr().out
    assert devices.main(["--kind", "realsense"]) == 0
    assert "Intel RealSense" in capsys.readouterr().out
