"""`rvdslam check`, `nodes` and `--help` load no heavy library (issue 18: start-up under 0.5 s).

Open3D, numba and scipy cost about 2 s of CPU to import; validation needs only each node class
and its Params, so node modules import them where they are used (setup, helpers).
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import REPO

HEAVY = ("open3d", "numba", "scipy", "meshio", "cv2")  # meshio, cv2: 0.1-0.5 s each
# Zenoh and Rerun are for running: the viewer's module once loaded Zenoh through telemetry
RUNNING = ("zenoh", "rerun")
GRAPH = ("pydantic", "numpy")  # `--help` loads no graph: 0.2 of its 0.3 s (python -X importtime)

# runs the CLI's main in this interpreter, then prints which heavy modules it loaded
WRAPPER = """
import sys
from rvdslam.runtime.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as e:
    code = e.code
print(f"LOADED:{{code or 0}}:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


def loaded_by(*argv: str) -> list[str]:
    """The heavy modules `rvdslam ARGV` imported, run in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-c", WRAPPER.format(heavy=HEAVY + RUNNING + GRAPH), *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    line = [x for x in out.stdout.splitlines() if x.startswith("LOADED:")]
    assert line, f"no report from rvdslam {' '.join(argv)}: {out.stdout[-500:]}{out.stderr[-2000:]}"
    code, modules = line[-1].removeprefix("LOADED:").split(":")
    assert code == "0", f"rvdslam {' '.join(argv)} exited {code}: {out.stderr[-2000:]}"
    return [m for m in modules.split(",") if m]


@pytest.mark.parametrize(
    "argv",
    [
        ("check", "graphs/default.yaml"),
        ("--help",),
        ("nodes",),
        ("nodes", "pose_graph"),
        ("nodes", "model_tracker"),
    ],
    ids=["check", "help", "nodes", "nodes-pose_graph", "nodes-model_tracker"],
)
def test_command_imports_no_heavy_library(argv: tuple[str, ...]) -> None:
    loaded = loaded_by(*argv)
    assert [m for m in loaded if m not in GRAPH] == []
    if argv == ("--help",):
        assert loaded == []
