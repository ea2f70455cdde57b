"""TUM RGB-D text files: trajectories (`t tx ty tz qx qy qz qw`) and timestamp indices."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from rvdslam.nodes.lib import se3


class TumFormatError(ValueError):
    """A malformed line in a TUM text file (names file and line)."""


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (N,) and poses (N,4,4) of a TUM trajectory file; `#` lines are comments.

    Every number must be finite, each quaternion non-zero, the stamps strictly increasing and
    the file not empty: a `TumFormatError` names the file and line otherwise.
    """
    path = Path(path)
    stamps: list[float] = []
    poses, where = [], 0
    for lineno, line in _data_lines(path, TumFormatError):
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise TumFormatError(
                f"{path}:{lineno}: expected 8 numbers 't tx ty tz qx qy qz qw', got {len(parts)}"
            )
        values = np.array([_number(path, lineno, p) for p in parts])
        if not np.linalg.norm(values[4:]) > 0:
            raise TumFormatError(f"{path}:{lineno}: zero quaternion (qx qy qz qw all 0)")
        _check_increasing(f"{path}:{lineno}", parts[0], values[0], stamps, where, TumFormatError)
        stamps.append(values[0])
        where = lineno
        poses.append(se3.from_tum(values[1:]))
    if not stamps:
        raise TumFormatError(f"{path}: no poses (empty, or only comments)")
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)


def _number(
    path: Path, lineno: int, token: str, error: type[TumFormatError] = TumFormatError
) -> float:
    """A finite float, or an `error` naming file, line and token."""
    try:
        value = float(token)
    except ValueError:
        raise error(f"{path}:{lineno}: {token!r} is not a number") from None
    if not np.isfinite(value):
        raise error(f"{path}:{lineno}: {token!r} is not a finite number")
    return value


def _check_increasing(
    where: str, token: str, stamp: float, stamps: list[float], prev_line: int, error: type
) -> None:
    """Stamps must increase strictly: a repeat or a step back names both lines."""
    if stamps and stamp <= stamps[-1]:
        what = "repeated" if stamp == stamps[-1] else "out of order"
        raise error(
            f"{where}: timestamp {token} {what} (line {prev_line} has "
            f"{stamps[-1]:.6f}); stamps must increase"
        )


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


# --- recordings in the TUM RGB-D layout: index files, intrinsics, scale ------------------


class RecordingError(TumFormatError):
    """A recording that cannot be read: the message names the file (and line)."""


class BadFrameError(RecordingError):
    """One frame's image is missing, unreadable, corrupt or of the wrong size or type."""


@dataclass
class Index:
    """A TUM index file (`rgb.txt`, `depth.txt`): stamps, file names and their line numbers."""

    path: Path
    stamps: np.ndarray
    files: list[str]
    lines: list[int]

    def __len__(self) -> int:
        return len(self.files)

    def where(self, k: int) -> str:
        """`file:line` of entry `k`, for messages."""
        return f"{self.path}:{self.lines[k]}"


def _data_lines(path: Path, error: type[TumFormatError] = RecordingError) -> list[tuple[int, str]]:
    """Non-comment, non-blank lines with their numbers; a missing file is an `error`."""
    if not path.is_file():
        raise error(f"{path}: missing file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: unreadable ({exc})") from exc
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if line and not line.startswith("#"):
            out.append((lineno, line))
    return out


def read_index(path: str | Path) -> Index:
    """Read `timestamp filename` lines: finite, strictly increasing stamps; file names relative
    and inside the recording (no `..`, no absolute path); not empty."""
    path = Path(path)
    stamps: list[float] = []
    files: list[str] = []
    lines: list[int] = []
    for lineno, line in _data_lines(path):
        parts = line.split()
        if len(parts) < 2:
            raise RecordingError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r}")
        t = _number(path, lineno, parts[0], RecordingError)
        prev = lines[-1] if lines else 0
        _check_increasing(f"{path}:{lineno}", parts[0], t, stamps, prev, RecordingError)
        name = PurePosixPath(parts[1].replace("\\", "/"))
        if name.is_absolute() or ".." in name.parts or PureWindowsPath(parts[1]).drive:
            raise RecordingError(
                f"{path}:{lineno}: file {parts[1]!r} points outside the recording; index "
                "entries must be relative paths inside its folder (e.g. depth/0001.png)"
            )
        stamps.append(t)
        files.append(parts[1])
        lines.append(lineno)
    if not files:
        raise RecordingError(f"{path}: empty index (no 'timestamp filename' lines)")
    return Index(path, np.array(stamps), files, lines)


def read_intrinsics(path: str | Path) -> np.ndarray:
    """`fx fy cx cy` (optionally followed by distortion coefficients) from `intrinsics.txt`."""
    path = Path(path)
    rows = _data_lines(path)
    if not rows:
        raise RecordingError(f"{path}: empty (expected 'fx fy cx cy')")
    lineno, line = rows[0]
    values = np.array(
        [_number(path, lineno, x, RecordingError) for x in line.replace(",", " ").split()]
    )
    if len(values) < 4 or values[0] <= 0 or values[1] <= 0:
        raise RecordingError(
            f"{path}:{lineno}: expected 'fx fy cx cy' with fx, fy > 0, got {line!r}"
        )
    return values


def read_scale(path: str | Path) -> float:
    """Depth units per metre from `scale.txt` (e.g. 1000 for millimetres)."""
    path = Path(path)
    rows = _data_lines(path)
    if not rows:
        raise RecordingError(f"{path}: empty (expected the depth units per metre)")
    lineno, line = rows[0]
    scale = _number(path, lineno, line.split()[0], RecordingError)
    if scale <= 0:
        raise RecordingError(f"{path}:{lineno}: depth scale must be > 0, got {scale}")
    return scale


def associate(a: np.ndarray, b: np.ndarray, max_gap: float) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of sorted stamps a[i], b[j] closer than `max_gap`, as the TUM
    `associate.py`: candidate pairs taken greedily from the smallest gap. Sorted by i."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return []
    pos = np.searchsorted(b, a)
    cand = []
    for i, p in enumerate(pos):
        for j in (p - 1, p, p + 1):
            if 0 <= j < len(b) and abs(a[i] - b[j]) <= max_gap:
                cand.append((abs(a[i] - b[j]), i, int(j)))
    cand.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest(query: np.ndarray, ref: np.ndarray, max_gap: float) -> np.ndarray:
    """For each query stamp the index of the nearest sorted `ref` stamp, -1 beyond `max_gap`."""
    query, ref = np.asarray(query, float), np.asarray(ref, float)
    if len(ref) == 0:
        return np.full(len(query), -1)
    j = np.searchsorted(ref, query)
    lo, hi = np.clip(j - 1, 0, len(ref) - 1), np.clip(j, 0, len(ref) - 1)
    pick = np.where(np.abs(ref[lo] - query) <= np.abs(ref[hi] - query), lo, hi)
    return np.where(np.abs(ref[pick] - query) <= max_gap, pick, -1)


def index_header(kind: str) -> str:
    """The two comment lines opening a TUM index file."""
    return f"# {kind} images\n# timestamp filename\n"


def format_index_line(stamp: float, filename: str) -> str:
    """One `timestamp filename` line."""
    return f"{stamp:.6f} {filename}\n"


def write_intrinsics(
    path: str | Path, fx: float, fy: float, cx: float, cy: float, distortion: Any = None
) -> None:
    """`intrinsics.txt` as the thesis writes it, plus OpenCV distortion coefficients if any."""
    values = [fx, fy, cx, cy, *([] if distortion is None else np.ravel(distortion).tolist())]
    head = "# fx fy cx cy" + (" k1 k2 p1 p2 [k3 ...]" if len(values) > 4 else "")
    Path(path).write_text(head + "\n" + " ".join(repr(float(v)) for v in values) + "\n")


def write_scale(path: str | Path, scale: float) -> None:
    """`scale.txt`: depth units per metre."""
    Path(path).write_text(f"# depth image scale factor\n{scale:g}\n")
