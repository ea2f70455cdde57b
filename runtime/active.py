"""Active runs on this host: the state folder `rvdslam ctl` and `rvdslam status` read.

Each running process writes `<pid>.json` (run id, graph, machine, control endpoints, nodes)
into a folder only its user can use: `$XDG_RUNTIME_DIR/rvdslam` when that is the user's own
private folder, else `<tmp>/rvdslam-<uid>` created 0700. A folder or entry owned by someone
else, a symlink, or a folder others may write is never trusted: whoever could plant an entry
could steer `ctl` to their own endpoints.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

log = logging.getLogger("rvdslam")


class StateDirError(RuntimeError):
    """The state folder exists but is not safe to use."""


def _private(path: Path) -> bool:
    st = path.lstat()
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def state_dir() -> Path:
    """The user's private state folder, made if needed; StateDirError if it is not private."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and Path(xdg).is_dir() and _private(Path(xdg)):
        path = Path(xdg) / "rvdslam"
    else:
        path = Path(tempfile.gettempdir()) / f"rvdslam-{os.getuid()}"
    with contextlib.suppress(FileExistsError):
        path.mkdir(mode=0o700)
    st = path.lstat()
    if stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and st.st_mode & 0o077:
        path.chmod(0o700)  # ours but open (made by an older rvdslam): close it
    if not _private(path):
        raise StateDirError(
            f"state folder {path} is not a private folder of this user (owner, mode or symlink): "
            f"remove it, or set XDG_RUNTIME_DIR to a folder of your own with mode 0700"
        )
    return path


def register(info: dict[str, Any]) -> Path:
    """Note this process's run in the state folder (readable by this user only)."""
    path = state_dir() / f"{os.getpid()}.json"
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), **info}, f)
    return path


def unregister() -> None:
    with contextlib.suppress(StateDirError):
        (state_dir() / f"{os.getpid()}.json").unlink(missing_ok=True)


def entries() -> list[dict[str, Any]]:
    """Processes of this user's runs that are still alive; foreign or stale entries skipped."""
    out = []
    for f in sorted(state_dir().glob("*.json")):
        try:
            st = f.lstat()
            if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid():
                log.warning("ignoring %s: not a regular file of this user", f)
                continue
            info = json.loads(f.read_text())
            os.kill(int(info["pid"]), 0)
        except ProcessLookupError:
            f.unlink(missing_ok=True)
            continue
        except (OSError, ValueError, KeyError, TypeError):
            continue
        out.append(info)
    return out
