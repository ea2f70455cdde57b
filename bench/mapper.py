"""TSDF mapper: integration rate at 10, 5 and 3 mm voxels, next to the raw Open3D calls.

For each voxel size the same frames (with their ground-truth poses) are fused three ways into
three maps, frame by frame in one loop (who goes first rotates), so that load from other
processes hits all alike; the overhead ratio is the median over frames of time / raw time:

- raw: `VoxelBlockGrid.compute_unique_block_coordinates` + `integrate` on tensors prepared
  before timing (the floor: no conversion at all);
- volume: `rvdslam.nodes.lib.tsdf_volume.TsdfVolume.integrate` from numpy arrays and a 4x4 pose;
- node: the `tsdf` mapper's `process` on `PosedFrame`s (meshing off).

Then the meshing time of the final map. Frames: the rendered scenario (box-filtered, its
defaults but `v_max` 380, as the scenario's floor reaches row 405 within 2.3 m) or
`redkitchen-50` (real Kinect v1, 640x480, a whole room: far more surface per frame).

    python bench/mapper.py [--source scenario|redkitchen] [--frames 60] [--voxels 0.01 0.005 0.003]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python bench/mapper.py`
from bench.figures import REDKITCHEN, figure  # noqa: E402
from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import PosedFrame, RGBDFrame
from rvdslam.nodes.lib.tsdf_volume import TsdfVolume
from rvdslam.nodes.mappers.tsdf import Tsdf


def scenario_frames(n: int, stride: int) -> list[RGBDFrame]:
    from rvdslam.nodes.drivers.scenario import Scenario
    from rvdslam.nodes.filters.box_filter import BoxFilter

    source = Scenario(frames=n * stride)
    box = BoxFilter(v_max=380)
    return [box.process("frames", source.frame(i))["frames"] for i in range(0, n * stride, stride)]


def redkitchen_frames(n: int, stride: int) -> list[RGBDFrame]:
    from rvdslam.nodes.drivers.tum_reader import TumReader

    reader = TumReader(path=str(REDKITCHEN), stride=stride, stop=n * stride)
    return [emitted["frames"] for emitted in reader.generate()]


def run(frames: list[RGBDFrame], voxel: float, args: argparse.Namespace) -> None:
    tag = f"{voxel * 1000:g}mm"
    kw = dict(
        voxel_size=voxel,
        block_resolution=args.block_resolution,
        trunc_voxel_multiplier=4.0,
        depth_max=args.depth_max,
        color=args.color,
    )
    volume = TsdfVolume(**kw)
    node = Tsdf(**kw)
    raw = TsdfVolume(**kw).grid  # same attributes and capacity, driven directly
    f0 = frames[0]
    K = o3c.Tensor(f0.K)
    depth_scale, dmax, trunc = f0.depth_scale, args.depth_max, 4.0
    prepared = [
        (
            o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth))),
            o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.color))),
            o3c.Tensor(se3.inv(f.gt_pose)),
        )
        for f in frames
    ]
    posed = [
        PosedFrame(**{k.name: getattr(f, k.name) for k in dataclasses.fields(f)}, pose=f.gt_pose)
        for f in frames
    ]

    def raw_step(i: int) -> None:
        d, c, E = prepared[i]
        blocks = raw.compute_unique_block_coordinates(d, K, E, depth_scale, dmax, trunc)
        if args.color:
            raw.integrate(blocks, d, c, K, K, E, depth_scale, dmax, trunc)
        else:
            raw.integrate(blocks, d, K, E, depth_scale, dmax, trunc)

    def volume_step(i: int) -> None:
        f = frames[i]
        volume.integrate(f.depth, f.color, (f.fx, f.fy, f.cx, f.cy), f.gt_pose, f.depth_scale)

    def node_step(i: int) -> None:
        node.process("frames", posed[i])

    steps = {"raw": raw_step, "volume": volume_step, "node": node_step}
    times = {name: np.zeros(len(frames)) for name in steps}
    order = list(steps)
    for i in range(len(frames)):
        order = order[1:] + order[:1]  # rotate who goes first: no method always pays the cache
        for name in order:
            t0 = time.perf_counter()
            steps[name](i)
            times[name][i] = time.perf_counter() - t0
    n = len(frames)
    goal = "30 Hz" if abs(voxel - 0.005) < 1e-9 else None
    t_raw = times["raw"].sum()
    # overhead: median over frames of the per-frame time ratio (robust to load spikes)
    ratio = {k: float(np.median(times[k] / times["raw"])) for k in ("volume", "node")}
    figure(f"mapper.raw_integrate_rate_{tag}", n / t_raw, "Hz")
    figure(
        f"mapper.volume_integrate_rate_{tag}",
        n / times["volume"].sum(),
        "Hz",
        ratio["volume"],
        "raw (median per frame)",
        goal,
    )
    figure(
        f"mapper.node_integrate_rate_{tag}",
        n / times["node"].sum(),
        "Hz",
        ratio["node"],
        "raw (median per frame)",
        "x1.2",
    )
    t0 = time.perf_counter()
    mesh = volume.extract_mesh()
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    raw.extract_triangle_mesh(3.0)
    t_raw_mesh = time.perf_counter() - t0
    figure(f"mapper.mesh_time_{tag}", t_mesh, "s", t_mesh / t_raw_mesh, "raw")
    figure(f"mapper.mesh_vertices_{tag}", len(mesh.vertices), "")
    figure(f"mapper.active_blocks_{tag}", volume.active_blocks, "")
    figure(f"mapper.voxel_memory_{tag}", volume.memory_bytes / 2**20, "MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=["scenario", "redkitchen"], default="scenario")
    ap.add_argument("--frames", type=int, default=60, help="frames per voxel size")
    ap.add_argument("--stride", type=int, default=1, help="take every n-th frame")
    ap.add_argument("--voxels", type=float, nargs="+", default=[0.01, 0.005, 0.003])
    ap.add_argument("--block-resolution", type=int, default=4)
    ap.add_argument("--depth-max", type=float, default=5.0)
    ap.add_argument("--no-color", dest="color", action="store_false")
    args = ap.parse_args()
    t0 = time.perf_counter()
    load = scenario_frames if args.source == "scenario" else redkitchen_frames
    frames = load(args.frames, args.stride)
    f = frames[0]
    print(
        f"# {args.source}: {len(frames)} frames {f.width}x{f.height}, colour {args.color}, "
        f"block_resolution {args.block_resolution}, loaded in {time.perf_counter() - t0:.1f} s, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    for voxel in args.voxels:
        run(frames, voxel, args)


if __name__ == "__main__":
    main()
