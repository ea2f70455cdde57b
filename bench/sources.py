"""Frames per second of the sources: tum_reader from disk, scenario rendering at 512x424,
RealSense playback, and the recorder's sustained write rate.

    .venv/bin/python bench/sources.py [--frames 60] [--repeat 2] [--targets] [--sensors-only]
                                      [--recorder-only]

One line per figure: `name value unit [ratio vs peer]`. The render rate is also given as a
ratio to the raw `RaycastingScene.cast_rays` call on the same rays and scene (the floor any
ray-cast renderer pays; ours casts only the target's window, the static background once, so
it can beat it); on a shared machine the absolute rates move with the load, the ratio
much less.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rvdslam.nodes.drivers.scenario import Scenario
from rvdslam.nodes.drivers.tum_reader import TumReader

ROOT = Path(__file__).resolve().parents[1]
REDKITCHEN = ROOT.parent / "shared" / "data" / "redkitchen-50"
SHIPPED = ROOT / "recordings" / "scenario-arc"


def reader_fps(path: Path, repeat: int) -> tuple[float, int]:
    """Frames per second of the file reader over the whole recording, best of `repeat`."""
    best, n = 0.0, 0
    for _ in range(repeat):
        reader = TumReader(path=str(path))
        t0 = time.perf_counter()
        n = sum(1 for _ in reader.generate())
        best = max(best, n / (time.perf_counter() - t0))
    return best, n


def render_fps(frames: int, noise: bool) -> tuple[float, float]:
    """Scenario frames per second (full frame: scene build, cast, shading, sensor model) and
    the raw cast_rays rate on the whole scene through every pixel, timed interleaved frame by
    frame so both see the same machine load."""
    s = Scenario(frames=frames, noise=noise, seed=0)
    s.frame(0)  # warm-up (numba kernel from its cache)
    scene = s.renderer.scene(s.target_pose(0))
    scene.cast_rays(s.renderer.rays)
    ours = raw = 0.0
    for i in range(frames):
        t0 = time.perf_counter()
        s.frame(i)
        t1 = time.perf_counter()
        scene.cast_rays(s.renderer.rays)
        t2 = time.perf_counter()
        ours, raw = ours + (t1 - t0), raw + (t2 - t1)
    return frames / ours, frames / raw


def target_fps(frames: int) -> dict[str, float]:
    """Scenario frames per second (with noise, tumbling at 10 deg/s) of every library target,
    rendered round-robin frame by frame so all see the same machine load."""
    from rvdslam.nodes.scene.targets import TARGET_NAMES

    sources = {
        n: Scenario(target=n, motion="tumble", spin_rate_dps=10.0, frames=frames)
        for n in TARGET_NAMES
    }
    busy = dict.fromkeys(sources, 0.0)
    for s in sources.values():
        s.frame(0)  # warm-up
    for i in range(frames):
        for n, s in sources.items():
            t0 = time.perf_counter()
            s.frame(i)
            busy[n] += time.perf_counter() - t0
    return {n: frames / b for n, b in busy.items()}


def window_cast_fps(frames: int) -> tuple[float, int]:
    """The cast the renderer really makes: the target alone, rays of its projected box."""
    import numpy as np
    import open3d as o3d

    s = Scenario(frames=frames, noise=False)
    r = s.renderer
    verts = (s.target.vertices @ s.target_pose(0)[:3, :3].T + s.target_pose(0)[:3, 3]).astype(
        np.float32
    )
    v0, v1, u0, u1 = r._window(verts)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), r._target_tris)
    rays = o3d.core.Tensor(r._rays_np[v0:v1, u0:u1])
    scene.cast_rays(rays)
    t0 = time.perf_counter()
    for _ in range(frames):
        scene.cast_rays(rays)
    return frames / (time.perf_counter() - t0), (v1 - v0) * (u1 - u0)


def realsense_playback_fps(
    width: int, height: int, frames: int, align: str, compress: bool
) -> float:
    """Frames per second of the realsense node playing a depth+colour .db3 as fast as taken
    (the SDK's playback, stamp matching, alignment, conversion). The recording is written by
    librealsense from the shipped scenario frames resized to `width`x`height`, with or
    without the recorder's compression (on by default in the SDK)."""
    import tempfile

    import cv2

    from rvdslam.nodes.drivers.realsense import RealSense
    from rvdslam.nodes.drivers.realsense_synth import Camera, Frame, write_recording

    source = [e["frames"] for e in TumReader(path=str(SHIPPED), stop=20).generate()]
    size = (width, height)
    shots = [
        Frame(
            cv2.resize(f.depth, size, interpolation=cv2.INTER_NEAREST),
            cv2.resize(f.color, size, interpolation=cv2.INTER_AREA),
        )
        for f in source
    ]
    cam = Camera((0.95 * width, 0.95 * width, width / 2, height / 2))
    stream = (
        Frame(shots[k % len(shots)].depth, shots[k % len(shots)].color, stamp_ms=1e3 + k * 1e3 / 30)
        for k in range(frames)
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = write_recording(f"{tmp}/take.db3", stream, cam, cam, size=size, compress=compress)
        node = RealSense(path=str(path), realtime_playback=False, align=align)
        t0 = time.perf_counter()
        n = sum(1 for _ in node.generate())
        fps = n / (time.perf_counter() - t0)
        node.close()
    if n != frames:
        raise RuntimeError(f"played {n} of {frames} frames")
    return fps


def recorder_fps(frames: int, **params: object) -> tuple[float, float, int]:
    """Frames per second the recorder (with `params`) sustains writing 512x424 RGB-D PNGs (the
    shipped scenario frames, cycled, so the PNG encoder sees real content): by the wall clock,
    and per CPU second of this process (the machine is shared), and the frames it missed."""
    import tempfile

    from rvdslam.nodes.sinks.recorder import Recorder
    from rvdslam.runtime.node import NodeContext

    source = [e["frames"] for e in TumReader(path=str(SHIPPED), stop=20).generate()]
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(context=NodeContext(out_dir=Path(tmp)), path="rec", **params)
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(frames):
            rec.process("frames", source[k % len(source)].replace(seq=k, stamp=k / 60.0))
        rec.finish()
        fps = frames / (time.perf_counter() - t0)
        cpu_fps = frames / (time.process_time() - c0)
        missed = rec.summary()["frames_missed"]
        rec.close()
        written = len((Path(tmp) / "rec" / "depth.txt").read_text().splitlines()) - 2
    if written != frames:
        raise RuntimeError(f"recorder wrote {written} of {frames} frames")
    return fps, cpu_fps, missed


# the recorder before issue 14's rate work: one writer thread, the encoder's defaults
RECORDER_BEFORE = {"writers": 1, "png_strategy": "default", "png_filter": "default"}


def recorder_figures(frames: int) -> None:
    """The recorder's rate as shipped, against the one-thread default-strategy writer, both
    measured here interleaved (before, after, before, after) so both see the same load."""
    runs: dict[str, list[tuple[float, float, int]]] = {"before": [], "after": []}
    for _ in range(2):
        runs["before"].append(recorder_fps(frames, **RECORDER_BEFORE))
        runs["after"].append(recorder_fps(frames))
    (b, b_cpu, _), (fps, cpu_fps, missed) = (max(r) for r in runs.values())
    print(
        f"recorder_512x424_rgbd_fps {fps:.1f} Hz {fps / 60:.2f}x goal 60 Hz, {fps / b:.2f}x "
        f"before ({b:.1f} Hz); {frames} of {frames} frames written, {missed} missed"
    )
    print(
        f"recorder_512x424_rgbd_cpu_fps {cpu_fps:.1f} Hz {cpu_fps / b_cpu:.2f}x before "
        f"({b_cpu:.1f} Hz; per CPU second of this process)"
    )


def stereo_depth_error(frames: int) -> tuple[float, float, float]:
    """Median and p95 |error| [m] of SGBM stereo depth (scenario stereo mode, 12 cm baseline)
    against the noise-free rendered depth where the target is about 2 m away, over `frames`
    frames 3 deg apart, and the fraction of those pixels that got a depth."""
    import numpy as np

    from rvdslam.nodes.filters.stereo_depth import StereoDepth

    s = Scenario(frames=frames, spin_rate_dps=45.0, stereo_baseline_m=0.12, noise=False)
    node = StereoDepth(num_disparities=64, block_size=5)
    errors, covered, total = [], 0, 0
    for step in s.generate():
        truth = step["frames"]
        est = node.process("pairs", step["stereo"])["frames"].depth_m()
        gt = truth.depth_m()
        near = (gt > 0) & (np.abs(gt - 2.0) < 0.4)
        ok = near & (est > 0)
        errors.append(np.abs(est[ok] - gt[ok]))
        covered, total = covered + int(ok.sum()), total + int(near.sum())
    e = np.concatenate(errors)
    return float(np.median(e)), float(np.percentile(e, 95)), covered / total


def sensor_figures(frames: int) -> None:
    median, p95, valid = stereo_depth_error(10)
    print(
        f"stereo_sgbm_depth_error_2m_median {median * 1000:.1f} mm (p95 {p95 * 1000:.1f} mm, "
        f"{valid:.0%} of target pixels matched)"
    )
    for w, h in ((640, 480), (848, 480)):
        for compress in (True, False):
            for align in ("depth_to_color", "none"):
                fps = realsense_playback_fps(w, h, frames, align, compress)
                tag = f"{w}x{h}_{align}_{'compressed' if compress else 'raw'}"
                print(f"realsense_playback_{tag}_fps {fps:.1f} Hz {fps / 90:.2f}x goal 90 Hz")
    recorder_figures(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames to render per figure")
    ap.add_argument("--repeat", type=int, default=2, help="passes over each recording (best)")
    ap.add_argument("--targets", action="store_true", help="also every library target's rate")
    ap.add_argument("--sensors-only", action="store_true", help="only RealSense and recorder")
    ap.add_argument("--recorder-only", action="store_true", help="only the recorder's rate")
    args = ap.parse_args()
    if args.recorder_only:
        recorder_figures(max(args.frames, 120))
        return
    sensor_figures(max(args.frames, 120))
    if args.sensors_only:
        return
    for name, path in (("redkitchen50", REDKITCHEN), ("scenario_arc", SHIPPED)):
        if path.is_dir():
            fps, n = reader_fps(path, args.repeat)
            print(f"tum_reader_{name}_fps {fps:.1f} Hz ({n} frames, file_reader)")
        else:
            print(f"tum_reader_{name}_fps nan Hz (missing {path})")
    for noise in (True, False):
        ours, raw = render_fps(args.frames, noise)
        tag = "noise" if noise else "clean"
        print(f"scenario_render_{tag}_512x424_fps {ours:.1f} Hz {ours / raw:.2f}x raw cast_rays")
    print(f"raycast_cast_rays_512x424_fps {raw:.1f} Hz 1.00x (whole scene, every pixel)")
    win, n_rays = window_cast_fps(args.frames)
    print(
        f"raycast_target_window_fps {win:.1f} Hz {win / raw:.2f}x raw cast_rays "
        f"({n_rays} rays: the per-frame cast the renderer makes)"
    )
    if args.targets:
        rates = target_fps(args.frames)
        for name, fps in rates.items():
            print(f"scenario_render_{name}_tumble_fps {fps:.1f} Hz {fps / rates['geo']:.2f}x geo")


if __name__ == "__main__":
    main()
