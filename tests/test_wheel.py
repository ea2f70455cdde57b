"""The wheel holds every module, shipped graph and sample file of the tree, and runs from a venv.

The build runs on a copy of the package's folders (no `build/` left in the checkout) with the
dev venv's setuptools; the fresh venv reuses the dev venv's dependencies through a `.pth` file
instead of installing them, so the whole test takes seconds.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.conftest import REPO

SHIPPED = ("runtime", "nodes", "graphs", "recordings/scenario-arc")
TOP_FILES = ("pyproject.toml", "README.md", "LICENSE", "__main__.py")


def source_files() -> set[str]:
    """Files the wheel must hold, as wheel paths (`rvdslam/...`)."""
    files = {f"rvdslam/{f}" for f in TOP_FILES if f.endswith(".py")}
    for folder in SHIPPED:
        for path in (REPO / folder).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts:
                keep = path.suffix == ".py" or folder in ("graphs", "recordings/scenario-arc")
                if keep and (folder != "graphs" or path.suffix == ".yaml"):
                    files.add("rvdslam/" + path.relative_to(REPO).as_posix())
    return files


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    for name in TOP_FILES:
        shutil.copy2(REPO / name, src / name)
    for folder in SHIPPED:
        shutil.copytree(REPO / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__"))
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", out, src],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    assert "warning" not in (build.stdout + build.stderr).lower(), build.stdout + build.stderr
    (whl,) = out.glob("rvdslam-*.whl")
    return whl


def test_wheel_holds_every_module_graph_and_sample_file(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    inside = {n for n in names if n.startswith("rvdslam/")}
    expected = source_files()
    assert not expected - inside, f"missing from the wheel: {sorted(expected - inside)}"
    assert not inside - expected, f"in the wheel but not the tree: {sorted(inside - expected)}"
    assert "rvdslam/graphs/default.yaml" in inside
    assert "rvdslam/recordings/scenario-arc/depth.txt" in inside
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: MIT" in text
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_shipped_graph_runs_from_the_installed_wheel(wheel: Path, tmp_path: Path) -> None:
    # no PYTHONPATH (conftest points it at the checkout) and no working-directory imports
    env = {"PATH": "/usr/bin:/bin", "RERUN_ANALYTICS": "0", "HOME": str(tmp_path)}
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", venv], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout.strip()
    pip = [sys.executable, "-m", "pip", "--python", str(python)]
    subprocess.run(
        [*pip, "install", "--quiet", "--no-deps", wheel], check=True, timeout=300, env=env
    )
    # then the dev venv's dependencies, without its editable rvdslam (a path line runs no .pth)
    (Path(site) / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    where = subprocess.run(
        [python, "-c", "import rvdslam.runtime.cli as c; print(c.__file__)"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    assert where.stdout.startswith(site), where.stdout + where.stderr
    installed = Path(site) / "rvdslam"
    work = tmp_path / "work"  # an empty folder: nothing here but what the wheel brings
    work.mkdir()
    run = subprocess.run(
        [python, "-m", "rvdslam", "run", installed / "graphs" / "replay.yaml", "--quiet"]
        + [
            "--out",
            tmp_path / "run",
            "--set",
            "camera.stop=5",
            "--set",
            "tracker.type=ground_truth",
        ]
        + ["--set", f"eval.gt_mesh={installed / 'recordings/scenario-arc/target.ply'}"],
        capture_output=True,
        text=True,
        cwd=work,
        timeout=300,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    lines = (tmp_path / "run" / "trajectory.txt").read_text().splitlines()
    assert len([line for line in lines if not line.startswith("#")]) == 5
    version = subprocess.run(
        [python, "-m", "rvdslam", "--version"], capture_output=True, text=True, env=env
    )
    assert version.stdout.strip() == "rvdslam 0.1.0", version.stdout + version.stderr
