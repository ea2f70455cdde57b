"""Which calls of the pipeline let other threads run: a ticker thread counts while the main
thread makes one call, and the share of the call's wall time the ticker spent neither on a
core nor waiting for one (Linux schedstat of its thread) is the share it was blocked: waiting
for the GIL. Near 0 %: the call releases the GIL (as a sleep does); near 100 %: it holds it,
and every other node of its process waits. Waiting for a core is not counted, so a call that
releases the GIL reads 0 on a loaded machine too; one that holds it reads less than 100 %
there, since the waiting ticker wakes every switch interval (5 ms) and queues for a core.

    python -m bench.gil
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
import open3d as o3d

from bench.figures import figure


class Ticker:
    """A thread counting as fast as the GIL and a core let it."""

    def __init__(self) -> None:
        self.ticks, self.stop = 0, False
        self.thread = threading.Thread(target=self._count, daemon=True)
        self.thread.start()

    def _count(self) -> None:
        while not self.stop:
            self.ticks += 1

    def _clock(self) -> float:
        """Seconds the ticker has run or waited for a core (its schedstat's first two)."""
        path = Path(f"/proc/self/task/{self.thread.native_id}/schedstat")
        run, wait = path.read_text().split()[:2]
        return (int(run) + int(wait)) / 1e9

    def blocked(self, call: Callable[[], object], repeats: int = 3) -> float:
        """The least share of `call`'s wall time the ticker was blocked, over `repeats`."""
        call()  # warm: compiled code, first allocations
        least = 1.0
        for _ in range(repeats):
            c0, w0 = self._clock(), time.perf_counter()
            call()
            wall = time.perf_counter() - w0
            least = min(least, 1 - (self._clock() - c0) / wall)
        return max(least, 0.0)


def _sum_sin(a: np.ndarray) -> float:  # pragma: no cover - compiled
    s = 0.0
    for i in range(a.size):
        s += np.sin(a[i])
    return s


def calls() -> dict[str, Callable[[], object]]:
    """The kinds of call the default graph makes, on inputs that take 0.1-1 s."""
    rng = np.random.default_rng(0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(200_000, 3))))
    cloud.estimate_normals()
    reg = o3d.pipelines.registration
    o3d.utility.set_max_threads(1)  # as nodes/lib/serial.py runs it
    sphere = o3d.t.geometry.TriangleMesh.from_legacy(
        o3d.geometry.TriangleMesh.create_sphere(1.0, 200)
    )
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(sphere)
    rays = scene.create_rays_pinhole(90, [0, 0, 0], [0, 0, 5], [0, 1, 0], 1000, 1000)
    a = rng.normal(size=10_000_000)
    held, released = numba.njit(_sum_sin), numba.njit(nogil=True)(_sum_sin)
    criteria = reg.ICPConvergenceCriteria(max_iteration=30)
    plane = reg.TransformationEstimationPointToPlane()
    return {
        "Open3D registration_icp": lambda: reg.registration_icp(
            cloud, cloud, 0.05, np.eye(4), plane, criteria
        ),
        "Open3D RaycastingScene.cast_rays": lambda: scene.cast_rays(rays),
        "numpy sin (10 M)": lambda: np.sin(a),
        "numba kernel": lambda: held(a),
        "numba kernel, nogil": lambda: released(a),
    }


def main() -> None:
    ticker = Ticker()
    figure("ticker blocked beside a sleep", 100 * ticker.blocked(lambda: time.sleep(0.2)), "%")
    for name, call in calls().items():
        share = 100 * ticker.blocked(call)
        figure(f"ticker blocked beside {name}", share, "%", goal="0: releases the GIL")
    ticker.stop = True


if __name__ == "__main__":
    main()
