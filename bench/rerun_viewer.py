"""Cost of the rerun_viewer sink per frame (save mode), against the 30 Hz frame budget.

Prints one line per figure: `name value unit [ratio vs peer]`. Frames are the real
redkitchen-50 frames (640x480 colour + depth) with a pose and, every 10 frames, a mesh.
    .venv/bin/python bench/rerun_viewer.py [--frames 200] [--mesh-res 60]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from bench.figures import REDKITCHEN
from rvdslam.nodes.lib import tum
from rvdslam.nodes.lib.messages import Mesh, Pose, RGBDFrame
from rvdslam.nodes.sinks.rerun_viewer import RerunViewer
from rvdslam.runtime.node import NodeContext


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="frames to log (the 50 repeat)")
    ap.add_argument("--mesh-res", type=int, default=60, help="sphere resolution of the mesh")
    ap.add_argument("--jpeg", type=int, default=0, help="jpeg_quality param (0 = raw colour)")
    args = ap.parse_args()

    stamps, gt = tum.read_trajectory(REDKITCHEN / "groundtruth.txt")
    frames = []
    for k, t in enumerate(stamps):
        name = f"{t:.6f}.png"
        depth = cv2.imread(str(REDKITCHEN / "depth" / name), cv2.IMREAD_UNCHANGED)
        color = cv2.cvtColor(cv2.imread(str(REDKITCHEN / "rgb" / name)), cv2.COLOR_BGR2RGB)
        frames.append((depth, color, gt[k]))
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=0.3, resolution=args.mesh_res)
    verts, tris = np.asarray(sphere.vertices), np.asarray(sphere.triangles)

    with tempfile.TemporaryDirectory() as tmp:
        node = RerunViewer(context=NodeContext(out_dir=Path(tmp)), jpeg_quality=args.jpeg)
        start = time.perf_counter()
        for k in range(args.frames):
            depth, color, T = frames[k % len(frames)]
            stamp = k / 30.0
            f = RGBDFrame(
                seq=k,
                stamp=stamp,
                depth=depth,
                color=color,
                fx=585.0,
                fy=585.0,
                cx=320.0,
                cy=240.0,
                gt_pose=T,
            )
            node.process("frames", f)
            node.process("poses", Pose(seq=k, stamp=stamp, T=T, gt_pose=T))
            if k % 10 == 9:
                node.process("mesh", Mesh(seq=k, stamp=stamp, vertices=verts, triangles=tris))
        node.finish()
        node.close()
        elapsed = time.perf_counter() - start
        size = (Path(tmp) / "viewer.rrd").stat().st_size
    per_frame_ms = 1000 * elapsed / args.frames
    budget_ms = 1000 / 30
    print(
        f"rerun_viewer_frame_ms {per_frame_ms:.2f} ms {per_frame_ms / budget_ms:.3f} vs 30Hz budget"
    )
    print(f"rerun_viewer_rate_hz {args.frames / elapsed:.1f} Hz")
    print(f"rerun_viewer_rrd_mb_per_frame {size / args.frames / 1e6:.3f} MB")
    print(f"rerun_viewer_mesh_triangles {len(tris)} triangles")


if __name__ == "__main__":
    main()
