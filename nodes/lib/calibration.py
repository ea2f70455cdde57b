"""Intrinsic and distortion calibration from views of a checkerboard or ChArUco board (OpenCV).

`detect` finds the board's corners in one grey image (sub-pixel refined) and pairs them with
their board coordinates; `calibrate` runs `cv2.calibrateCamera` on every view that showed the
board and reports the RMS and per-view reprojection errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

Pattern = Literal["checkerboard", "charuco"]
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
MIN_CHARUCO_CORNERS = 6  # fewer constrain a view's pose too weakly to help the estimate


@dataclass(frozen=True)
class Board:
    """A calibration target. `cols` x `rows`: inner corners (checkerboard) or squares (ChArUco)."""

    pattern: Pattern = "checkerboard"
    cols: int = 9
    rows: int = 6
    square_m: float = 0.03
    marker_m: float = 0.022  # ChArUco only
    dictionary: str = "DICT_4X4_50"  # ChArUco only

    def charuco(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def corners(self) -> np.ndarray:
        """Board coordinates (N,3) of the checkerboard's inner corners, row by row."""
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        return np.hstack([grid * self.square_m, np.zeros((len(grid), 1))]).astype(np.float32)


def detect(gray: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """(object points Nx3, image points Nx2) of the board in one image, None if not found."""
    if board.pattern == "checkerboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
        if not found:
            return None
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX)
        return board.corners(), corners.reshape(-1, 2)
    charuco = board.charuco()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(charuco).detectBoard(gray)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    obj, img = charuco.matchImagePoints(corners, ids)  # type: ignore[call-overload]  # cv2 stubs: Mat only
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


@dataclass
class Calibration:
    """The estimate and how well it explains the views."""

    K: np.ndarray
    distortion: np.ndarray  # OpenCV order k1 k2 p1 p2 k3
    rms_px: float
    size: tuple[int, int]  # (width, height)
    view_errors_px: list[float] = field(default_factory=list)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        return (float(self.K[0, 0]), float(self.K[1, 1]), float(self.K[0, 2]), float(self.K[1, 2]))


def calibrate(
    views: list[tuple[np.ndarray, np.ndarray]], size: tuple[int, int], k3: bool = True
) -> Calibration:
    """Intrinsics and distortion from (object, image) point pairs of at least three views."""
    if len(views) < 3:
        raise ValueError(f"{len(views)} view(s) showed the board; calibration needs at least 3")
    obj = [o for o, _ in views]
    img = [i.reshape(-1, 1, 2) for _, i in views]
    flags = 0 if k3 else cv2.CALIB_FIX_K3
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
    errors = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        errors.append(float(np.sqrt(np.mean(np.sum((proj - i) ** 2, axis=2)))))
    return Calibration(K, dist.ravel()[:5], float(rms), size, errors)
