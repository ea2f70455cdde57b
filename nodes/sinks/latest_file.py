"""What the mesh and point-cloud writers share: write the newest message to a file, atomically.

Each arrival can replace the file (`every`), so a run that is stopped or crashes still leaves
the latest model; the file is written under a temporary name in the same folder, read back and
checked (`check`: the counts a subclass expects), and only then moved into place, so a reader
never sees half a file and a full disk is a `WriteError` naming the file, not a truncated one. `keep_all` also keeps one
numbered file per arrival (`mesh_0001.ply`, ...) for a time lapse; the plain path then gets
the last message at the end of the stream.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field, field_validator

from rvdslam.runtime.files import write_atomic
from rvdslam.runtime.messages import Message
from rvdslam.runtime.node import Emitted, Params, Sink


class LatestFileParams(Params):
    suffixes: ClassVar[tuple[str, ...]] = ()  # the file types a writer supports

    path: str = Field("out.ply", description="output file, relative to the run folder")
    every: bool = Field(
        True, description="rewrite the file on every arrival (off: only the last, at the end)"
    )
    keep_all: bool = Field(False, description="also keep a numbered file per arrival")

    @field_validator("path")
    @classmethod
    def _known_suffix(cls, path: str) -> str:
        suffix = Path(path).suffix.lower()
        if cls.suffixes and suffix not in cls.suffixes:
            raise ValueError(
                f"unsupported file type {suffix or '(none)'!r}, use one of {' '.join(cls.suffixes)}"
            )
        return path


def numbered(path: Path, n: int) -> Path:
    """`mesh.ply` -> `mesh_0003.ply`."""
    return path.with_name(f"{path.stem}_{n:04d}{path.suffix}")


class LatestFileWriter(Sink):
    """Base of the writers: subclasses declare `inputs` and implement `write`."""

    Params = LatestFileParams
    params: LatestFileParams

    def setup(self) -> None:
        self.received = 0
        self.files_written = 0
        self._last: Message | None = None
        self._last_written = True  # the plain path holds the last message (nothing yet)

    def write(self, path: Path, msg: Message) -> None:
        """Write one message to `path` (the suffix selects the format)."""
        raise NotImplementedError

    def check(self, path: Path, msg: Message) -> str | None:
        """What is wrong with the file just written for `msg` (read back), or None."""
        return None

    def _write(self, path: Path, msg: Message) -> None:
        write_atomic(path, lambda tmp: self.write(tmp, msg), lambda tmp: self.check(tmp, msg))
        self.files_written += 1

    def process(self, port: str, msg: Message) -> Emitted:
        self.received += 1
        self._last = msg
        target = self.ctx.path(self.params.path)
        if self.params.keep_all:
            self._write(numbered(target, self.received), msg)
        if self.params.every:
            self._write(target, msg)
        self._last_written = self.params.every
        return None

    def finish(self) -> Emitted:
        if self._last is not None and not self._last_written:
            self._write(self.ctx.path(self.params.path), self._last)
            self._last_written = True
        return None

    def summary(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "files_written": self.files_written,
            "path": str(self.ctx.path(self.params.path)),
        }
