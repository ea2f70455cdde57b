"""The optional sensor libraries: which are importable, what to install when one is not, and
the error every sensor source raises when its device fails (`SensorError`).

Each sensor node imports its library through `require`, so a missing library gives the same
one-paragraph install message wherever it is noticed (`rvdslam nodes NAME`, `check`, `run`,
`devices`): the registry reports an `ImportError` from a node module as a usage error (exit 2).
"""

from __future__ import annotations

import ctypes
import importlib
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class Backend:
    """One sensor library: the module to import and how to get it."""

    name: str
    module: str
    sensor: str
    install: str
    library: str | None = None  # a shared library the module loads only when a sensor opens


BACKENDS: dict[str, Backend] = {
    "realsense": Backend(
        "realsense",
        "pyrealsense2",
        "Intel RealSense (D4xx, L515)",
        "pip install pyrealsense2 (the project's realsense extra: the wheel of librealsense)",
    ),
    "kinect2": Backend(
        "kinect2",
        "pylibfreenect2",
        "Microsoft Kinect v2",
        "build libfreenect2 (README, section 'Kinect v2'), then "
        "LIBFREENECT2_INSTALL_PREFIX=<prefix> pip install pylibfreenect2 (the kinect2 extra)",
    ),
    "azure_kinect": Backend(
        "azure_kinect",
        "open3d",
        "Microsoft Azure Kinect",
        "install the Azure Kinect Sensor SDK (libk4a1.4, libk4a1.4-dev) so that Open3D's "
        "AzureKinectSensor can load libk4a (README, section 'Azure Kinect')",
        library="libk4a.so",  # Open3D dlopens it on connect and aborts the process without it
    ),
}


class SensorError(RuntimeError):
    """A sensor could not be opened or stopped delivering frames (every sensor source)."""


class BackendMissing(ImportError):
    """A sensor library is not installed; the message says what to install."""


def message(name: str, reason: str) -> str:
    b = BACKENDS[name]
    return f"the {name} node needs {b.module} for the {b.sensor}, which is unusable here ({reason}); {b.install}"


def require(name: str) -> ModuleType:
    """Import backend `name`'s module (and load its library) or raise `BackendMissing`."""
    b = BACKENDS[name]
    if b.library is not None:  # first: a missing SDK is found without importing Open3D (1 s)
        try:
            ctypes.CDLL(b.library)
        except OSError as exc:
            raise BackendMissing(message(name, f"cannot load {b.library}: {exc}")) from None
    try:
        return importlib.import_module(b.module)
    except ImportError as exc:
        raise BackendMissing(message(name, f"cannot import {b.module}: {exc}")) from None


def missing() -> dict[str, str]:
    """Backend name -> install message, for every backend that cannot be used here."""
    out = {}
    for name in BACKENDS:
        try:
            require(name)
        except BackendMissing as exc:
            out[name] = str(exc)
    return out
