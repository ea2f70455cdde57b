"""Writes poses as TUM trajectory lines as they arrive (flushed, so a crash loses nothing).

A failed write or flush (a full disk) is a `WriteError` naming the file; at the end of the
stream the files are synced and read back, and a line count short of what was written is an
error too.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any

from pydantic import Field

from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.messages import Pose
from rvdslam.runtime.files import WriteError, free_space_note, guard, sync
from rvdslam.runtime.node import Emitted, Params, Sink

_HEADER = "# timestamp tx ty tz qx qy qz qw\n"


class TrajectoryWriterParams(Params):
    path: str = Field(
        "trajectory.txt", min_length=1, description="TUM trajectory file (relative: run folder)"
    )
    gt_path: str = Field(
        "", description="also write the poses' ground truth here, e.g. groundtruth.txt ('': no)"
    )
    include_lost: bool = Field(
        True, description="also write poses flagged tracking lost (the held last pose)"
    )


class TrajectoryWriter(Sink):
    """Writes each pose as a TUM line `t tx ty tz qx qy qz qw`, flushed line by line.

    With `gt_path`, the ground truth the poses carry goes to a second TUM file (poses without
    ground truth are skipped there). A reset writes a comment line and carries on.
    """

    Params = TrajectoryWriterParams
    inputs = {"poses": Pose}

    def setup(self) -> None:
        self.written = 0
        self.skipped_lost = 0
        self.gt_written = 0
        self._file: IO[str] | None = None
        self._gt_file: IO[str] | None = None

    def _open(self, path: str, what: str) -> IO[str]:
        target = self.ctx.path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        f = open(target, "w")  # noqa: SIM115 - held open for the run, closed in close()
        self._write(f, f"# {what} written by rvdslam node {self.ctx.name}\n{_HEADER}")
        return f

    @staticmethod
    def _write(f: IO[str], text: str) -> None:
        def write() -> None:
            f.write(text)
            f.flush()

        guard(Path(f.name), write)

    def process(self, port: str, msg: Pose) -> None:
        if self._file is None:
            self._file = self._open(self.params.path, "trajectory (T_map_camera)")
        if msg.tracking_ok or self.params.include_lost:
            self._write(self._file, tum.format_pose_line(msg.stamp, msg.T))
            self.written += 1
        else:
            self.skipped_lost += 1
        if self.params.gt_path and msg.gt_pose is not None:
            if self._gt_file is None:
                self._gt_file = self._open(self.params.gt_path, "ground truth")
            self._write(self._gt_file, tum.format_pose_line(msg.stamp, msg.gt_pose))
            self.gt_written += 1

    def finish(self) -> Emitted:
        """Sync both files and read them back: every pose written must be there."""
        for f, want in ((self._file, self.written), (self._gt_file, self.gt_written)):
            if f is None:
                continue
            path = Path(f.name)
            guard(path, f.flush)
            guard(path, lambda p=path: sync(p))
            text = path.read_text()
            got = sum(1 for line in text.splitlines() if line and not line.startswith("#"))
            if got != want or not text.endswith("\n"):
                raise WriteError(
                    f"{path}: incomplete ({got} of {want} poses on disk); {free_space_note(path)}"
                )
        return None

    def reset(self) -> None:
        for f in (self._file, self._gt_file):
            if f is not None:
                self._write(f, "# reset\n")

    def close(self) -> None:
        for f in (self._file, self._gt_file):
            if f is not None and not f.closed:
                try:
                    f.close()
                except OSError as exc:  # every line was flushed: only a failed one is pending
                    self.ctx.log.warning("%s: closing: %s", f.name, exc)
        self._file = self._gt_file = None

    def summary(self) -> dict[str, Any]:
        return {
            "poses_written": self.written,
            "lost_skipped": self.skipped_lost,
            "gt_poses_written": self.gt_written,
        }
