"""`rvdslam devices`: the sensors connected here, of every supported kind, and missing backends.

Each backend is asked through its own library (librealsense's context, libfreenect2's
enumeration, libk4a's installed-device count); a backend that cannot be used is reported with
its install message instead. Exit 0, or 2 when a kind asked for with `--kind` (or every kind)
has no usable backend.
"""

from __future__ import annotations

import argparse
import ctypes
import json
from collections import defaultdict
from typing import Any

from rvdslam.nodes.drivers import backends
from rvdslam.runtime.exits import EXIT_USAGE


def realsense_devices() -> list[dict[str, Any]]:
    """Every RealSense camera: name, serial, firmware and its stream modes."""
    rs = backends.require("realsense")
    out = []
    for dev in rs.context().query_devices():
        info = {
            k: dev.get_info(getattr(rs.camera_info, k))
            for k in ("name", "serial_number", "firmware_version", "usb_type_descriptor")
            if dev.supports(getattr(rs.camera_info, k))
        }
        modes: dict[str, set[str]] = defaultdict(set)
        for sensor in dev.query_sensors():
            for pr in sensor.get_stream_profiles():
                if pr.is_video_stream_profile():
                    vp = pr.as_video_stream_profile()
                    key = f"{pr.stream_name()} {pr.format().name}"
                    modes[key].add(f"{vp.width()}x{vp.height()}@{vp.fps()}")
        info["streams"] = {k: sorted(v) for k, v in sorted(modes.items())}
        out.append(info)
    return out


def kinect2_devices() -> list[dict[str, Any]]:
    """Every Kinect v2 libfreenect2 enumerates, by serial."""
    fn2 = backends.require("kinect2")
    fn = fn2.Freenect2()
    return [
        {"serial_number": fn.getDeviceSerialNumber(i).decode(), "streams": KINECT2_STREAMS}
        for i in range(fn.enumerateDevices())
    ]


KINECT2_STREAMS = {"depth/ir": ["512x424@30"], "color": ["1920x1080@30"]}


def azure_kinect_devices() -> list[dict[str, Any]]:
    """Every Azure Kinect libk4a counts, by index (what the azure_kinect node's `device` takes)."""
    backends.require("azure_kinect")
    k4a = ctypes.CDLL(backends.BACKENDS["azure_kinect"].library)
    k4a.k4a_device_get_installed_count.restype = ctypes.c_uint32
    return [{"device": i} for i in range(k4a.k4a_device_get_installed_count())]


LISTERS = {
    "realsense": realsense_devices,
    "kinect2": kinect2_devices,
    "azure_kinect": azure_kinect_devices,
}


def survey(kinds: list[str]) -> dict[str, dict[str, Any]]:
    """kind -> {"devices": [...]} or {"missing": install message}."""
    out: dict[str, dict[str, Any]] = {}
    for kind in kinds:
        try:
            out[kind] = {"devices": LISTERS[kind]()}
        except backends.BackendMissing as exc:
            out[kind] = {"missing": str(exc)}
        except RuntimeError as exc:  # the library is there but the query failed (USB rights)
            out[kind] = {"devices": [], "error": str(exc)}
    return out


def render(report: dict[str, dict[str, Any]]) -> str:
    lines = []
    for kind, r in report.items():
        sensor = backends.BACKENDS[kind].sensor
        if "missing" in r:
            lines.append(f"{kind}: backend missing - {r['missing']}")
            continue
        devices = r["devices"]
        note = f" ({r['error']})" if "error" in r else ""
        lines.append(f"{kind}: {len(devices)} {sensor} connected{note}")
        for d in devices:
            head = ", ".join(f"{k}={v}" for k, v in d.items() if k != "streams")
            lines.append(f"  {head}")
            for stream, modes in d.get("streams", {}).items():
                lines.append(f"    {stream}: {' '.join(modes)}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """List connected sensors of every supported kind and say which backends are missing."""
    ap = argparse.ArgumentParser(
        prog="rvdslam devices",
        description="List connected RealSense, Kinect v2 and Azure Kinect sensors (serials, "
        "streams, modes) and say which backends are missing and how to install them.",
    )
    ap.add_argument(
        "--kind", action="append", choices=list(LISTERS), help="only this kind (repeatable)"
    )
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    args = ap.parse_args(argv)
    kinds = args.kind or list(LISTERS)
    report = survey(kinds)
    print(json.dumps(report, indent=2) if args.json else render(report))
    usable = [k for k in kinds if "missing" not in report[k]]
    return 0 if usable and (not args.kind or len(usable) == len(kinds)) else EXIT_USAGE
