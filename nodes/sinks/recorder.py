"""Record frames to disk in the TUM RGB-D layout, streaming (nothing is held in memory).

Layout (thesis 5.5.5): `rgb/<stamp>.png` (8-bit colour), `depth/<stamp>.png` (16-bit),
`rgb.txt`, `depth.txt`, `intrinsics.txt`, `scale.txt`, and `groundtruth.txt` when frames
carry a ground-truth pose. PNGs are encoded and written by a small pool of writer threads
(OpenCV's encoder releases the GIL), at most two frames per writer in flight; a frame's index
lines are written, in frame order, once its images are on disk, and flushed, so a run stopped
half-way leaves a readable recording of the frames so far. Every PNG's size on disk is
checked; a failed write (a full disk) is a `WriteError` naming the file, and at the end the
index files are read back and counted. Frames the source numbered but the recorder never
received (dropped upstream) are counted from gaps in `seq`.
"""

from __future__ import annotations

import shutil
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.runtime.files import WriteError, guard
from rvdslam.runtime.messages import Message
from rvdslam.runtime.node import Emitted, Params, Sink

LAYOUT_FILES = ("rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.txt", "scale.txt")
LAYOUT_DIRS = ("rgb", "depth")
# How the PNG encoder works, both lossless. Measured (CPU per 512x424 RGB-D frame of the
# shipped arc at level 1, then 640x480 redkitchen frames): zlib's default strategy with
# libpng's default filters 20.2 ms, 225 KB (30.6 ms, 593 KB); RLE with the fast filters
# (none, sub, up, chosen per row) 8.4 ms, 214 KB (21.0 ms, 536 KB); RLE with all five
# filters 12.3 ms, 213 KB; RLE with sub alone 6.8 ms but 251 KB. By OpenCV's names: cv2 is
# imported where it is used (`rvdslam nodes` loads every node module).
PNG_STRATEGIES = {
    "rle": "IMWRITE_PNG_STRATEGY_RLE",
    "default": "IMWRITE_PNG_STRATEGY_DEFAULT",
    "filtered": "IMWRITE_PNG_STRATEGY_FILTERED",
    "huffman": "IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY",
}
PNG_FILTERS = {
    "fast": "IMWRITE_PNG_FAST_FILTERS",
    "all": "IMWRITE_PNG_ALL_FILTERS",
    "sub": "IMWRITE_PNG_FILTER_SUB",
    "up": "IMWRITE_PNG_FILTER_UP",
    "none": "IMWRITE_PNG_FILTER_NONE",
}


class RecordingExists(FileExistsError):
    """The folder already holds a recording: new frames would mix with its stale ones."""


def existing_recording(folder: Path) -> list[Path]:
    """The recording files and image folders already in `folder` (empty: none)."""
    found = [folder / n for n in LAYOUT_FILES if (folder / n).is_file()]
    return found + [
        folder / d for d in LAYOUT_DIRS if (folder / d).is_dir() and any((folder / d).iterdir())
    ]


def remove_recording(folder: Path, extra: tuple[str, ...] = ()) -> None:
    """Delete a recording's files and image folders from `folder` (nothing else in it)."""
    for path in existing_recording(folder) + [folder / n for n in extra if (folder / n).is_file()]:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


class Recorder(Sink):
    """Write frames as a TUM RGB-D recording (rgb/, depth/, index files, intrinsics, gt)."""

    inputs: ClassVar = {"frames": RGBDFrame}

    class Params(Params):
        path: str = Field("recording", description="output folder (relative: in the run folder)")
        png_compression: int = Field(
            1, ge=0, le=9, description="PNG compression level (0-9; 1 is fast, 3+ smaller)"
        )
        png_strategy: Literal["rle", "default", "filtered", "huffman"] = Field(
            "rle", description="zlib strategy of the PNG encoder (rle: fastest, lossless)"
        )
        png_filter: Literal["fast", "all", "sub", "up", "none", "default"] = Field(
            "fast",
            description="PNG row filters tried (fast: none/sub/up per row; default: libpng's)",
        )
        writers: int = Field(
            2, ge=1, le=16, description="threads encoding and writing PNGs (frames in parallel)"
        )

    def setup(self) -> None:
        self.root: Path | None = None
        self.files: dict[str, IO[str]] = {}
        self.frames = self.gt_frames = self.color_frames = self.bytes = 0
        self.intrinsics: tuple[float, ...] | None = None
        self.intrinsics_changes = 0
        self.last_stamp = -np.inf
        self.last_seq: int | None = None
        self.missed = 0  # frames numbered by the source that never reached the recorder
        self.pool = ThreadPoolExecutor(self.params.writers, thread_name_prefix="recorder")
        # per frame in flight: its images' write, then its index lines (kind, text)
        self.pending: deque[tuple[Future[int], list[tuple[str, str]]]] = deque()

    def _open(self, frame: RGBDFrame) -> None:
        """Create the folders and write intrinsics and scale from the first frame."""
        self.root = self.ctx.path(self.params.path)
        if existing_recording(self.root):
            raise RecordingExists(
                f"{self.root} already holds a recording "
                f"({', '.join(p.name for p in existing_recording(self.root))}): new frames "
                "would mix with its stale ones; record into another folder or remove it"
            )
        (self.root / "depth").mkdir(parents=True, exist_ok=True)
        (self.root / "rgb").mkdir(exist_ok=True)
        self.files["depth"] = open(self.root / "depth.txt", "w")  # noqa: SIM115 - closed in close()
        self.files["depth"].write(tum.index_header("depth"))
        self.intrinsics = (frame.fx, frame.fy, frame.cx, frame.cy)
        tum.write_intrinsics(self.root / "intrinsics.txt", *self.intrinsics, frame.distortion)
        tum.write_scale(self.root / "scale.txt", frame.depth_scale)

    def _index(self, kind: str) -> IO[str]:
        """The index file `kind` (rgb, groundtruth), opened on first use."""
        if kind not in self.files:
            f = open(self.root / f"{kind}.txt", "w")  # noqa: SIM115 - closed in close()
            if kind == "groundtruth":
                f.write(
                    "# ground truth trajectory (T_map_camera)\n# timestamp tx ty tz qx qy qz qw\n"
                )
            else:
                f.write(tum.index_header("color"))
            self.files[kind] = f
        return self.files[kind]

    def _write_pngs(self, images: list[tuple[str, np.ndarray]]) -> int:
        """Encode and write one frame's images (in a writer thread); the bytes written."""
        import cv2

        written = 0
        for rel, image in images:
            path = self.root / rel
            p = self.params
            flags = [cv2.IMWRITE_PNG_COMPRESSION, p.png_compression]
            flags += [cv2.IMWRITE_PNG_STRATEGY, getattr(cv2, PNG_STRATEGIES[p.png_strategy])]
            if p.png_filter != "default":
                flags += [cv2.IMWRITE_PNG_FILTER, getattr(cv2, PNG_FILTERS[p.png_filter])]
            ok, data = cv2.imencode(".png", image, flags)
            if not ok:
                raise OSError(f"{path}: OpenCV could not encode the image as PNG")
            guard(path, lambda path=path, data=data: path.write_bytes(data.tobytes()))
            if path.stat().st_size != data.size:
                raise WriteError(f"{path}: {path.stat().st_size} of {data.size} bytes on disk")
            written += data.size
        return written

    def process(self, port: str, msg: Message) -> Emitted:
        import cv2

        frame: RGBDFrame = msg  # type: ignore[assignment]
        if self.root is None:
            self._open(frame)
        if (frame.fx, frame.fy, frame.cx, frame.cy) != self.intrinsics:
            self.intrinsics_changes += 1  # the layout holds one set; counted in the summary
        if self.last_seq is not None and frame.seq > self.last_seq + 1:
            self.missed += frame.seq - self.last_seq - 1
        self.last_seq = frame.seq
        name = f"{frame.stamp:.6f}"
        if frame.stamp <= self.last_stamp:  # keep file names unique and the index increasing
            name = f"{frame.stamp:.6f}_{frame.seq}"
        self.last_stamp = max(self.last_stamp, frame.stamp)
        images = [(f"depth/{name}.png", np.ascontiguousarray(frame.depth, dtype=np.uint16))]
        lines = [("depth", tum.format_index_line(frame.stamp, f"depth/{name}.png"))]
        if frame.color is not None:
            bgr = cv2.cvtColor(np.ascontiguousarray(frame.color, dtype=np.uint8), cv2.COLOR_RGB2BGR)
            images.append((f"rgb/{name}.png", bgr))
            lines.append(("rgb", tum.format_index_line(frame.stamp, f"rgb/{name}.png")))
        if frame.gt_pose is not None:
            pose = np.asarray(frame.gt_pose)
            lines.append(("groundtruth", tum.format_pose_line(frame.stamp, pose)))
        self.pending.append((self.pool.submit(self._write_pngs, images), lines))
        self._collect(in_flight=2 * self.params.writers)
        return None

    def _collect(self, in_flight: int) -> None:
        """Index the frames whose images are on disk, in frame order, waiting for the oldest
        while more than `in_flight` frames are pending (0: all). A failed write raises here."""
        while self.pending and (self.pending[0][0].done() or len(self.pending) > in_flight):
            write, lines = self.pending.popleft()
            self.bytes += write.result()
            for kind, text in lines:
                self._line(kind, text)
            self.frames += 1
            self.color_frames += any(kind == "rgb" for kind, _ in lines)
            self.gt_frames += any(kind == "groundtruth" for kind, _ in lines)

    def _line(self, kind: str, text: str) -> None:
        f = self.files[kind] if kind == "depth" else self._index(kind)

        def write() -> None:
            f.write(text)
            f.flush()

        guard(Path(f.name), write)

    def finish(self) -> Emitted:
        """Wait for the writers, flush the index files and read them back: one entry per
        frame written."""
        self._collect(in_flight=0)
        if self.missed:
            self.ctx.log.warning(
                "%d frame(s) numbered by the source never reached the recorder "
                "(dropped upstream; give its input a lossless queue)",
                self.missed,
            )
        for f in self.files.values():
            guard(Path(f.name), f.flush)
        counts = {"depth": self.frames, "rgb": self.color_frames, "groundtruth": self.gt_frames}
        for kind, f in self.files.items():
            path = Path(f.name)
            got = sum(
                1 for line in path.read_text().splitlines() if line and not line.startswith("#")
            )
            if got != counts[kind]:
                raise WriteError(f"{path}: incomplete ({got} of {counts[kind]} entries on disk)")
        return None

    def close(self) -> None:
        self.pool.shutdown(wait=True)  # images in flight land; their index lines do not
        for f in self.files.values():
            try:
                f.close()
            except OSError as exc:  # every line was flushed: only a failed one is pending
                self.ctx.log.warning("%s: closing: %s", f.name, exc)
        self.files = {}

    def reset(self) -> None:
        """Keep recording into the same files: a reset must never truncate what is on disk."""

    def summary(self) -> dict[str, Any]:
        return {
            "path": str(self.root) if self.root else None,
            "frames": self.frames,
            "color_frames": self.color_frames,
            "gt_frames": self.gt_frames,
            "bytes": self.bytes,
            "frames_missed": self.missed,
            "intrinsics_changes": self.intrinsics_changes,
        }
