"""TUM RGB-D text files: trajectories (`t tx ty tz qx qy qz qw`) and timestamp indices."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rvdslam.nodes import se3


class TumFormatError(ValueError):
    """A malformed line in a TUM text file (names file and line)."""


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (N,) and poses (N,4,4) of a TUM trajectory file; `#` lines are comments."""
    path = Path(path)
    stamps, poses = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise TumFormatError(
                f"{path}:{lineno}: expected 8 numbers 't tx ty tz qx qy qz qw', got {len(parts)}"
            )
        try:
            values = np.array([float(p) for p in parts])
        except ValueError as exc:
            raise TumFormatError(f"{path}:{lineno}: {exc}") from exc
        stamps.append(values[0])
        poses.append(se3.from_tum(values[1:]))
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)


def format_pose_line(stamp: float, T: np.ndarray) -> str:
    """One TUM trajectory line."""
    return f"{stamp:.6f} " + " ".join(f"{x:.9f}" for x in se3.to_tum(T)) + "\n"


def write_trajectory(
    path: str | Path, stamps: np.ndarray, poses: np.ndarray, header: str = ""
) -> None:
    """Write a whole TUM trajectory file."""
    with open(path, "w") as f:
        f.write(f"# {header or 'trajectory'}\n# timestamp tx ty tz qx qy qz qw\n")
        for t, T in zip(stamps, poses, strict=True):
            f.write(format_pose_line(float(t), T))
