"""Replay a recording in the TUM RGB-D layout: the thesis's two virtual sensors.

- `file_reader`: frames as fast as the pipeline takes them (unpaced, lossless);
- `virtual_camera`: at the recorded frame rate. The node only declares it (`paced = True`,
  `rate_hz` estimated from the stamps); the runtime paces emission by the message stamps in
  realtime and counts the frames nobody took in time.

`rate_hz` makes the recording a sensor of another rate (a 15 Hz recording replayed as a 30 Hz
camera): the stamps are rescaled about the first frame's, so the runtime paces by them and
every node sees that rate; each frame keeps its own ground truth (matched by frame, not by the
new stamp).

Frames pair `depth.txt` with `rgb.txt` by nearest timestamp within `max_gap_s` (as TUM's
`associate.py`) or line by line (as the thesis); ground truth attaches by nearest stamp (or
line). Index problems (missing file, unreadable, out-of-order or repeated stamps, an empty
index, missing intrinsics or scale with no param to replace them) raise `RecordingError`
before anything is emitted; a bad frame (missing, unreadable or corrupt PNG, wrong size or
bit depth) raises `BadFrameError`, or is skipped and counted with `on_bad_frame: skip`.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.depth_check import range_warning
from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.lib.tum import BadFrameError, RecordingError
from rvdslam.runtime.node import Emitted, Params, Source

__all__ = ["BadFrameError", "RecordingError", "TumReader"]


@dataclass(frozen=True)
class Camera:
    """Intrinsics, depth units per metre and OpenCV distortion of a known camera or dataset."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float
    distortion: tuple[float, ...] = ()


# Published calibrations. TUM RGB-D: the colour camera of each Freiburg Kinect (its depth is
# registered to colour; k1 k2 p1 p2 k3), depth in units of 1/5000 m. Kinect v2: the depth
# camera at 512x424 as the scenario renders it, mm. 7-Scenes: 585/320/240, mm (what
# redkitchen-50's intrinsics.txt holds). ICL-NUIM in the TUM layout: 481.2/480.0 about the
# image centre, 1/5000 m (its fy is given as -480 for a flipped y; images here are upright).
CAMERAS: dict[str, Camera] = {
    "tum_fr1": Camera(517.3, 516.5, 318.6, 255.3, 5000, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "tum_fr2": Camera(
        520.9, 521.0, 325.1, 249.7, 5000, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
    ),
    "tum_fr3": Camera(535.4, 539.2, 320.1, 247.6, 5000),
    "kinect_v2": Camera(366.2, 366.2, 259.7, 202.2, 1000),
    "7scenes": Camera(585.0, 585.0, 320.0, 240.0, 1000),
    "icl_nuim": Camera(481.2, 480.0, 319.5, 239.5, 5000),
}
SENSOR_RANGE_M = (0.15, 12.0)  # what RGB-D cameras measure; beyond it the scale is wrong
TUM_FOLDER = re.compile(r"freiburg([123])", re.I)  # rgbd_dataset_freiburg1_xyz, ...


def detect_camera(root: Path) -> str | None:
    """The preset a folder's name gives away: a TUM RGB-D benchmark sequence (freiburgN)."""
    m = TUM_FOLDER.search(root.resolve().name)
    return f"tum_fr{m.group(1)}" if m else None


class TumReader(Source):
    """Read a TUM RGB-D recording (file reader or virtual camera), with ground truth if present."""

    outputs: ClassVar = {"frames": RGBDFrame}
    rate_hz: float = 30.0
    paced: bool = False

    class Params(Params):
        path: str = Field(
            "recordings/scenario-arc",
            description="recording folder (relative: the run folder, the graph's folder, then "
            "the shipped data)",
        )
        mode: Literal["file_reader", "virtual_camera"] = Field(
            "file_reader", description="file_reader: unpaced; virtual_camera: recorded rate"
        )
        pairing: Literal["timestamp", "line"] = Field(
            "timestamp", description="pair rgb/depth/gt by nearest timestamp or by line number"
        )
        max_gap_s: float = Field(
            0.02, ge=0, le=10, description="largest stamp gap for timestamp pairing [s]"
        )
        start: int = Field(0, ge=0, description="first frame (after pairing)")
        stop: int | None = Field(None, ge=0, description="frame to stop before (None: all)")
        stride: int = Field(1, ge=1, le=10000, description="take every n-th frame")
        rate_hz: float | None = Field(
            None,
            gt=0,
            le=1000,
            description="be a sensor of this rate: stamps rescaled about the first frame's, "
            "ground truth kept per frame (None: the recorded rate)",
        )
        color: bool = Field(True, description="read colour images (False: depth only)")
        ground_truth: bool = Field(True, description="attach groundtruth.txt when present")
        fx: float | None = Field(None, gt=0, description="focal length x [px] (over the file)")
        fy: float | None = Field(None, gt=0, description="focal length y [px] (over the file)")
        cx: float | None = Field(None, description="principal point x [px] (over the file)")
        cy: float | None = Field(None, description="principal point y [px] (over the file)")
        depth_scale: float | None = Field(
            None, gt=0, description="depth units per metre (over scale.txt)"
        )
        camera: Literal[
            "auto", "files", "tum_fr1", "tum_fr2", "tum_fr3", "kinect_v2", "7scenes", "icl_nuim"
        ] = Field(
            "auto",
            description="intrinsics and depth scale: a preset (tum_fr1..3, kinect_v2, 7scenes, "
            "icl_nuim), the folder's intrinsics.txt/scale.txt (files), or auto: the files, else "
            "the preset a TUM folder name (freiburgN) gives; fx..depth_scale params win",
        )
        on_bad_frame: Literal["error", "skip"] = Field(
            "error", description="a bad image: stop with an error, or skip and count it"
        )

    def setup(self) -> None:
        p = self.params
        self.root = self.ctx.input_path(p.path)  # run folder, graph's folder, shipped data
        if not self.root.is_dir():
            raise RecordingError(f"{self.root}: recording folder not found")
        depth = tum.read_index(self.root / "depth.txt")
        rgb = tum.read_index(self.root / "rgb.txt") if p.color else None
        self.depth_index, self.rgb_index = depth, rgb
        self.distortion: np.ndarray | None = None
        self.notes: list[str] = []
        self.preset = self._preset()
        self.K = self._intrinsics()
        self.depth_scale = self._scale()
        for note in self.notes:
            self.ctx.log.info("%s: note: %s", self.ctx.name, note)

        pairs = self._pairs(depth, rgb)
        gt_of = self._ground_truth(depth, pairs)

        stop = len(pairs) if p.stop is None else min(p.stop, len(pairs))
        keep = range(p.start, stop, p.stride)
        self.frames = [(pairs[k][0], pairs[k][1], int(gt_of[k])) for k in keep]
        if not self.frames:
            raise RecordingError(
                f"{self.root}: start={p.start} stop={p.stop} stride={p.stride} select no frame "
                f"of {len(pairs)}"
            )
        stamps = depth.stamps[[d for d, _, _ in self.frames]]
        self.recorded_hz = float(1.0 / np.median(np.diff(stamps))) if len(stamps) > 1 else 30.0
        self.rate_hz = p.rate_hz or self.recorded_hz
        self.stamp0, self.time_scale = float(stamps[0]), self.recorded_hz / self.rate_hz
        self.paced = p.mode == "virtual_camera"
        self.size: tuple[int, int] | None = None  # (height, width) of the first frame read
        self.read = self.skipped = self.gt_frames = 0
        self.skipped_reasons: list[str] = []
        if p.on_bad_frame == "error":  # a missing image is an error before anything runs
            for d, c, _ in self.frames:
                self._exists(depth, d)
                if rgb is not None:
                    self._exists(rgb, c)

    def _pairs(self, depth: tum.Index, rgb: tum.Index | None) -> list[tuple[int, int]]:
        """(depth line, colour line) pairs, by timestamp or line number (-1: no colour)."""
        p = self.params
        if rgb is None:
            pairs = [(k, -1) for k in range(len(depth))]
        elif p.pairing == "line":
            pairs = [(k, k) for k in range(min(len(depth), len(rgb)))]
        else:
            pairs = [(j, i) for i, j in tum.associate(rgb.stamps, depth.stamps, p.max_gap_s)]
            pairs.sort()
        self.unpaired = {"depth": len(depth) - len(pairs)}
        if rgb is not None:
            self.unpaired["rgb"] = len(rgb) - len(pairs)
        if not pairs:
            raise RecordingError(
                f"{self.root}: no depth/colour pairs within max_gap_s={p.max_gap_s} s "
                f"({depth.path.name} {depth.stamps[0]:.6f}.., {rgb.path.name} {rgb.stamps[0]:.6f}..)"
            )
        return pairs

    def _ground_truth(self, depth: tum.Index, pairs: list[tuple[int, int]]) -> np.ndarray:
        """The ground-truth line of each pair (-1: none), by nearest stamp or by line."""
        p = self.params
        gt_path = self.root / "groundtruth.txt"
        gt_of = np.full(len(pairs), -1)
        self.gt_poses = np.zeros((0, 4, 4))
        if p.ground_truth and gt_path.is_file():
            try:
                gt_stamps, self.gt_poses = tum.read_trajectory(gt_path)
            except tum.TumFormatError as exc:  # names file and line
                raise RecordingError(str(exc)) from exc
            d_idx = np.array([d for d, _ in pairs])
            if p.pairing == "line":
                gt_of = np.where(d_idx < len(gt_stamps), d_idx, -1)
            else:
                gt_of = tum.nearest(depth.stamps[d_idx], gt_stamps, p.max_gap_s)
        return gt_of

    def _preset(self) -> str | None:
        """The preset in use: the one asked for, or the one auto finds for a folder without
        intrinsics.txt; None: the files."""
        p = self.params
        if p.camera == "files":
            return None
        if p.camera != "auto":
            return p.camera
        if (self.root / "intrinsics.txt").is_file():
            return None
        found = detect_camera(self.root)
        if found:
            self.notes.append(
                f"{self.root}: no intrinsics.txt; camera {found} from the folder name "
                f"({'no scale.txt: ' if not (self.root / 'scale.txt').is_file() else ''}"
                f"depth {CAMERAS[found].depth_scale:g} units per metre, the TUM benchmark's)"
            )
        return found

    def _intrinsics(self) -> np.ndarray:
        p = self.params
        given = [p.fx, p.fy, p.cx, p.cy]
        path = self.root / "intrinsics.txt"
        if all(v is not None for v in given):
            return np.array(given, dtype=float)
        if self.preset is not None:
            cam = CAMERAS[self.preset]
            self.distortion = np.array(cam.distortion) if cam.distortion else None
            K = [cam.fx, cam.fy, cam.cx, cam.cy]
        elif not path.is_file():
            missing = [n for n, v in zip(("fx", "fy", "cx", "cy"), given, strict=True) if v is None]
            raise RecordingError(
                f"{path}: missing, and no params {', '.join(missing)} to replace it "
                f"(set fx, fy, cx, cy, or camera: one of {', '.join(CAMERAS)})"
            )
        else:
            values = tum.read_intrinsics(path)
            if len(values) > 4:  # distortion coefficients after fx fy cx cy (OpenCV order)
                self.distortion = values[4:]
            K = values[:4]
        return np.array([g if g is not None else k for g, k in zip(given, K, strict=True)])

    def _scale(self) -> float:
        if self.params.depth_scale is not None:
            return float(self.params.depth_scale)
        path = self.root / "scale.txt"
        if self.preset is not None and (self.params.camera != "auto" or not path.is_file()):
            return CAMERAS[self.preset].depth_scale
        if not path.is_file():
            raise RecordingError(
                f"{path}: missing, and no depth_scale param to replace it (TUM benchmark "
                f"folders: 5000, or camera: one of {', '.join(CAMERAS)})"
            )
        return tum.read_scale(path)

    def _exists(self, index: tum.Index, k: int) -> None:
        if not (self.root / index.files[k]).is_file():
            raise BadFrameError(f"{index.where(k)}: {index.files[k]}: missing file")

    def _imread(self, index: tum.Index, k: int, depth: bool) -> np.ndarray:
        """Decode one PNG and check its type and size; errors name the index file and line."""
        import cv2

        rel = index.files[k]
        path = self.root / rel
        where = f"{index.where(k)}: {rel}"
        if not path.is_file():
            raise BadFrameError(f"{where}: missing file")
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            raise BadFrameError(f"{where}: unreadable ({exc})") from exc
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if img is None:
            raise BadFrameError(f"{where}: corrupt or not an image (cannot decode)")
        channels = 1 if img.ndim == 2 else img.shape[2]
        bits = img.dtype.itemsize * 8
        if depth and (img.dtype != np.uint16 or channels != 1):
            raise BadFrameError(
                f"{where}: depth must be 16-bit, 1 channel; got {bits}-bit, {channels} channel(s)"
            )
        if not depth:
            if img.dtype != np.uint8 or channels not in (1, 3, 4):
                raise BadFrameError(
                    f"{where}: colour must be 8-bit, 1/3/4 channels; got {bits}-bit, "
                    f"{channels} channel(s)"
                )
            code = {1: cv2.COLOR_GRAY2RGB, 3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}[channels]
            img = cv2.cvtColor(img, code)
        if self.size is None:
            self.size = img.shape[:2]
        if img.shape[:2] != self.size:
            h, w = self.size
            raise BadFrameError(
                f"{where}: image is {img.shape[1]}x{img.shape[0]}, expected {w}x{h} "
                "(the recording's first frame)"
            )
        return img

    def stamp(self, d: int) -> float:
        """The stamp of depth line `d` at this sensor's rate (the recorded one unchanged)."""
        t = float(self.depth_index.stamps[d])
        return t if self.time_scale == 1 else self.stamp0 + (t - self.stamp0) * self.time_scale

    def read_frame(self, n: int) -> RGBDFrame:
        """Frame `n` of the selection (raises `BadFrameError` for a bad image)."""
        d, c, g = self.frames[n]
        depth = self._imread(self.depth_index, d, depth=True)
        color = self._imread(self.rgb_index, c, depth=False) if c >= 0 else None
        fx, fy, cx, cy = self.K
        images = self.ctx.in_loan("frames", depth=depth, color=color)  # sent with no copy
        return RGBDFrame(
            seq=n,
            stamp=self.stamp(d),
            **images,
            depth_scale=self.depth_scale,
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            gt_pose=self.gt_poses[g].copy() if g >= 0 else None,
            distortion=None if self.distortion is None else self.distortion.copy(),
        )

    def length(self) -> int:
        return len(self.frames)

    def generate(self) -> Iterator[Emitted]:
        for n in range(len(self.frames)):
            try:
                frame = self.read_frame(n)
            except BadFrameError as exc:
                if self.params.on_bad_frame == "error":
                    raise
                self.skipped += 1
                if len(self.skipped_reasons) < 10:
                    self.skipped_reasons.append(str(exc))
                self.ctx.log.warning("skipped frame: %s", exc)
                continue
            if self.read == 0:  # a wrong depth scale shows in the first frame already
                warning = range_warning(frame, *SENSOR_RANGE_M, f"{self.ctx.name} (a depth camera)")
                if warning:
                    self.ctx.log.warning(
                        "%s: depth_scale %g: %s", self.ctx.name, frame.depth_scale, warning
                    )
                    self.notes.append(warning)
            self.read += 1
            self.gt_frames += frame.gt_pose is not None
            yield {"frames": frame}

    def summary(self) -> dict[str, Any]:
        return {
            "path": str(self.root),
            "mode": self.params.mode,
            "frames": len(self.frames),
            "read": self.read,
            "skipped": self.skipped,
            "skipped_reasons": self.skipped_reasons,
            "gt_frames": self.gt_frames,
            "unpaired": self.unpaired,
            "rate_hz": self.rate_hz,
            "recorded_rate_hz": self.recorded_hz,
            "camera": self.preset or "files",
            "notes": self.notes,
        }
