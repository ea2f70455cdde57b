"""`rvdslam calibrate RECORDING`: intrinsics and distortion from a board recording (OpenCV).

Reads the colour images of a TUM-layout recording (`rgb.txt`), finds a checkerboard or a
ChArUco board in each, calibrates, prints the reprojection error, and writes `intrinsics.txt`
(fx fy cx cy k1 k2 p1 p2 k3, as `tum_reader` and `undistort` read it) next to the images plus
`calibration.json` with the details. An `intrinsics.txt` already there is kept as
`intrinsics.txt.orig`. Exit 0 done, 1 too few views showed the board, 2 bad arguments or input.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.calibration import Board, Calibration, calibrate, detect
from rvdslam.runtime.exits import EXIT_FAILED, EXIT_USAGE


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rvdslam calibrate",
        description="Estimate intrinsics and distortion from a recording of a checkerboard or "
        "ChArUco board and write intrinsics.txt next to it.",
        epilog="Example: rvdslam calibrate recordings/board --pattern checkerboard --cols 9 "
        "--rows 6 --square-mm 30",
    )
    ap.add_argument("recording", type=Path, help="TUM-layout folder with rgb.txt")
    ap.add_argument("--pattern", choices=["checkerboard", "charuco"], default="checkerboard")
    ap.add_argument("--cols", type=int, default=9, help="inner corners (checkerboard) or squares")
    ap.add_argument("--rows", type=int, default=6, help="inner corners (checkerboard) or squares")
    ap.add_argument("--square-mm", type=float, default=30.0, help="square side [mm]")
    ap.add_argument("--marker-mm", type=float, default=22.0, help="ChArUco marker side [mm]")
    ap.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary")
    ap.add_argument("--max-views", type=int, default=40, help="views used, evenly spread")
    ap.add_argument("--no-k3", action="store_true", help="fix k3 = 0 (narrow lenses)")
    ap.add_argument("--dry-run", action="store_true", help="report only, write nothing")
    return ap


def load_views(root: Path, board: Board, max_views: int) -> tuple[list, tuple[int, int], int]:
    """Board detections of up to `max_views` images, the image size and how many were read."""
    index = tum.read_index(root / "rgb.txt")
    picks = np.unique(
        np.linspace(0, len(index) - 1, min(max_views, len(index))).round().astype(int)
    )
    views, size = [], None
    for k in picks:
        gray = cv2.imread(str(root / index.files[k]), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise tum.BadFrameError(f"{index.where(k)}: {index.files[k]}: missing or unreadable")
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise tum.BadFrameError(f"{index.where(k)}: image size differs from the first")
        found = detect(gray, board)
        if found is not None:
            views.append(found)
    return views, size, len(picks)


def write(root: Path, cal: Calibration, board: Board, used: int, read: int) -> None:
    target = root / "intrinsics.txt"
    keep = root / "intrinsics.txt.orig"
    if target.exists() and not keep.exists():
        shutil.copy2(target, keep)
    tum.write_intrinsics(target, *cal.intrinsics, cal.distortion)
    report = {
        "intrinsics": dict(zip(("fx", "fy", "cx", "cy"), cal.intrinsics, strict=True)),
        "distortion": dict(
            zip(("k1", "k2", "p1", "p2", "k3"), cal.distortion.tolist(), strict=True)
        ),
        "rms_reprojection_px": cal.rms_px,
        "view_errors_px": cal.view_errors_px,
        "image_size": list(cal.size),
        "views_used": used,
        "images_read": read,
        "board": board.__dict__,
    }
    (root / "calibration.json").write_text(json.dumps(report, indent=2) + "\n")


def main(argv: list[str]) -> int:
    """Estimate intrinsics and distortion from a checkerboard or ChArUco recording."""
    args = build_parser().parse_args(argv)
    board = Board(
        args.pattern,
        args.cols,
        args.rows,
        args.square_mm / 1000,
        args.marker_mm / 1000,
        args.dictionary,
    )
    if args.pattern == "charuco" and not hasattr(cv2.aruco, args.dictionary):
        print(
            f"error: --dictionary {args.dictionary}: not an OpenCV ArUco dictionary",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        views, size, read = load_views(args.recording, board, args.max_views)
    except tum.RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{args.recording}: the {args.pattern} board found in {len(views)} of {read} images")
    try:
        cal = calibrate(views, size, k3=not args.no_k3)
    except ValueError as exc:
        print(f"error: {exc} (check --pattern, --cols and --rows)", file=sys.stderr)
        return EXIT_FAILED
    fx, fy, cx, cy = cal.intrinsics
    print(f"fx {fx:.3f}  fy {fy:.3f}  cx {cx:.3f}  cy {cy:.3f}  [px]")
    print("distortion k1 k2 p1 p2 k3: " + " ".join(f"{d:.6f}" for d in cal.distortion))
    print(
        f"reprojection error: RMS {cal.rms_px:.3f} px, worst view {max(cal.view_errors_px):.3f} px"
    )
    if not args.dry_run:
        write(args.recording, cal, board, len(views), read)
        print(f"wrote {args.recording / 'intrinsics.txt'} and calibration.json")
    return 0
