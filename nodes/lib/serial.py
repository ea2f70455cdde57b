"""Open3D reductions run on one thread, so the same input gives the same bits.

Open3D parallelises its tensor reductions (ICP and RGB-D odometry normal equations) with
oneTBB, whose parallel sums add in an order that varies from run to run: on the shipped
scenario arc, two identical runs of `model_tracker` (icp) differed by 0.4 mm after 30 frames
and `rgbd_odometry` by 0.05 mm, and such differences grow chaotically over a revolution
(issue 12 saw 0.245 m against 1.345 m ATE). With one thread both were bit for bit equal.
Threaded TSDF integration / ray casting differed too (model_tracker, both aligners: 2e-5 m
from the second frame, in about half of the runs of the determinism test, whose cause inside
Open3D was not isolated); with the whole tracker step on one thread, 4 of 4 runs were equal.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def open3d_serial() -> Iterator[None]:
    """Limit Open3D to one CPU thread inside the block, restoring the previous limit after."""
    import open3d as o3d  # here: node modules importing this load without Open3D

    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous)
