"""Shared fixtures: the repository root, the real data, and running graphs in real processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("RVDSLAM_DATA", REPO.parent / "shared" / "data"))  # as bench/figures
REDKITCHEN = DATA / "redkitchen-50"
CLI = [sys.executable, "-m", "rvdslam.runtime.cli"]

os.environ.setdefault("RERUN_ANALYTICS", "0")
# Test graphs name `tests.nodes:...` types; rvdslam never imports from the working directory,
# so every process a test starts (and the `process:` workers they start) finds them here.
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(REPO), *([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])]
)


@pytest.fixture(autouse=True)
def private_state(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Path:
    """Each test's runs list themselves in a state folder of its own (XDG_RUNTIME_DIR, 0700),
    so `ctl`/`status` in one test never see the runs of tests running at the same time."""
    path = tmp_path_factory.mktemp("xdg")
    path.chmod(0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(path))
    return path


def write_graph(tmp_path: Path, text: str, name: str = "graph.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def rvdslam(*args: str, timeout: float = 240, **kw: Any) -> subprocess.CompletedProcess:
    """Run the CLI in a real process from the repository root."""
    return subprocess.run(
        [*CLI, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout, **kw
    )


def spawn(*args: str, **kw: Any) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


def read_summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


@pytest.fixture
def redkitchen() -> Path:
    if not REDKITCHEN.exists():
        pytest.skip(f"real data not found at {REDKITCHEN}")
    return REDKITCHEN


def wait_until(predicate: Any, timeout: float = 20.0) -> None:
    """Poll `predicate` until it holds; fail the test after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)
