"""Writing files that are either complete or absent: atomic, synced, checked, and named on error.

`write_atomic` writes under a temporary name in the target's folder, flushes it to the disk
(`fsync`: a full disk shows here, not after the rename), lets the caller check what landed
(a size, a read-back count) and only then moves it onto the target with `os.replace`. A
failure raises `WriteError`, which names the file and the free space, and leaves the previous
version of the file in place. Measured: Open3D's PLY writer reports success on a full tmpfs
and leaves a file with 0 of 39,600 triangles, so a check of what was written is needed.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable
from pathlib import Path

FULL_BYTES = 1 << 20  # less than this free: call the disk full in messages


class WriteError(OSError):
    """A file could not be written completely; the message names it (the old one is kept)."""

    def __str__(self) -> str:  # the message alone, without OSError's "[Errno N]" prefix
        return self.strerror or super().__str__()


def free_space_note(path: Path) -> str:
    """'disk full (0.0 MB free ...)' or '12.3 MB free ...' for the folder of `path`."""
    try:
        free = shutil.disk_usage(path.parent if path.parent.exists() else Path.cwd()).free
    except OSError:
        return "free space unknown"
    where = f"on the file system of {path.parent}"
    if free < FULL_BYTES:
        return f"the disk is full ({free / 1e6:.1f} MB free {where})"
    return f"{free / 1e6:.1f} MB free {where}"


def sync(path: Path) -> None:
    """Flush a written file's data to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(
    path: Path,
    write: Callable[[Path], object],  # what it returns is ignored (write_text's count)
    check: Callable[[Path], str | None] | None = None,
) -> None:
    """`write(tmp)`, sync, `check(tmp)` (a problem or None), then move onto `path`.

    Raises `WriteError` naming `path` when writing fails or the check finds a problem; the
    temporary file is removed and a previous `path` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        write(tmp)
        if not tmp.is_file():
            raise WriteError(errno.EIO, f"{path}: nothing was written")
        sync(tmp)
        problem = check(tmp) if check is not None else None
        if problem:
            raise WriteError(
                errno.EIO, f"{path}: incomplete ({problem}); {free_space_note(path)}; not replaced"
            )
        os.replace(tmp, path)
    except WriteError:
        raise
    except OSError as exc:
        raise WriteError(
            exc.errno or errno.EIO,
            f"{path}: not written ({exc.strerror or exc}); {free_space_note(path)}; "
            "a previous version, if any, is kept",
        ) from exc
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(
    path: Path, text: str, check: Callable[[Path], str | None] | None = None
) -> None:
    """`write_atomic` of a text file; by default checks the size on disk."""

    def size_check(tmp: Path) -> str | None:
        want, got = len(text.encode("utf-8")), tmp.stat().st_size
        return None if want == got else f"{got} of {want} bytes on disk"

    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), check or size_check)


def guard(path: Path, action: Callable[[], None]) -> None:
    """Run `action` (a write or flush to `path`); an OSError becomes a `WriteError` naming it."""
    try:
        action()
    except WriteError:
        raise
    except OSError as exc:
        raise WriteError(
            exc.errno or errno.EIO,
            f"{path}: write failed ({exc.strerror or exc}); {free_space_note(path)}",
        ) from exc
