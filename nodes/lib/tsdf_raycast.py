"""Depth-only ray casting of a voxel-block TSDF (numba): the model view a tracker aligns to.

Open3D's CPU ray caster (`VoxelBlockGrid.ray_cast`, 0.20) copies its whole block hash map at
every call (`*TBBHashBackend::GetImpl()`), so its cost grows with the map, not with the image:
on redkitchen-50 at 5 mm voxels a 160x120 ray cast took 42 ms CPU, about 30 ms of it the copy
of 17,662 blocks. This kernel marches rays as Open3D's do (a missing block skipped by its
length, the nearest voxel read, steps of TSDF x truncation, the same interpolated zero
crossing), through a dense lookup of only the blocks searched, built per call from Open3D's
own `HashMap.find`; the voxels are read in place (zero-copy views of the grid's buffers).
Rays start where they enter the box of the searched blocks, not at Open3D's per-tile range,
so samples fall elsewhere by a fraction of a voxel (tests/test_model_tracker.py compares the
two). 42 ms became 22 ms there; at 640x480 257 became 156 ms. Depth only: all a tracker needs.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def block_lookup(keys, buf_indices, found):  # pragma: no cover - compiled
    """A dense int32 grid over the keys' bounding box: buffer index of each block, -1 if none;
    and the box's first block coordinate."""
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = keys[0, a]
        hi[a] = keys[0, a]
    for i in range(keys.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], keys[i, a])
            hi[a] = max(hi[a], keys[i, a])
    lookup = np.full((hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1), -1, np.int32)
    for i in range(keys.shape[0]):
        if found[i]:
            lookup[keys[i, 0] - lo[0], keys[i, 1] - lo[1], keys[i, 2] - lo[2]] = buf_indices[i]
    return lookup, lo


@numba.njit(cache=True)
def _entry_exit(origin, direction, box_lo, box_hi, t_min, t_max):  # pragma: no cover
    """The ray's parameter interval inside the axis-aligned box, within [t_min, t_max]."""
    t0, t1 = t_min, t_max
    for a in range(3):
        if direction[a] == 0.0:
            if origin[a] < box_lo[a] or origin[a] > box_hi[a]:
                return 1.0, 0.0
            continue
        ta = (box_lo[a] - origin[a]) / direction[a]
        tb = (box_hi[a] - origin[a]) / direction[a]
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    return t0, t1


@numba.njit(cache=True)
def _march(tsdf, weight, lookup, lo, o, d, t, t_end, voxel, res, trunc, w_min):  # pragma: no cover
    """Depth of the first +/- zero crossing of a trusted voxel along o + t d, 0 if none.

    Open3D's march: a missing block is skipped by one block length, a voxel (the one holding
    the point) moves the ray by its TSDF times the truncation, at least one voxel."""
    block = voxel * res
    t_prev, tsdf_prev, value = t, -1.0, 1.0
    while t < t_end:
        p0, p1, p2 = o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]
        b0, b1, b2 = int(np.floor(p0 / block)), int(np.floor(p1 / block)), int(np.floor(p2 / block))
        i0, i1, i2 = b0 - lo[0], b1 - lo[1], b2 - lo[2]
        buf = -1
        if 0 <= i0 < lookup.shape[0] and 0 <= i1 < lookup.shape[1] and 0 <= i2 < lookup.shape[2]:
            buf = lookup[i0, i1, i2]
        if buf < 0:
            t_prev = t
            t += block
            continue
        x = min(max(int((p0 - b0 * block) / voxel), 0), res - 1)
        y = min(max(int((p1 - b1 * block) / voxel), 0), res - 1)
        z = min(max(int((p2 - b2 * block) / voxel), 0), res - 1)
        tsdf_prev, value = value, tsdf[buf, z, y, x]
        if value <= 0 and tsdf_prev > 0 and weight[buf, z, y, x] >= w_min:
            return (t * tsdf_prev - t_prev * value) / (tsdf_prev - value)
        t_prev = t
        t += max(value * trunc, voxel)
    return 0.0


@numba.njit(cache=True)
def raycast_depth(  # pragma: no cover - compiled
    tsdf, weight, lookup, lo, T_world_cam, K, width, height, voxel, res, trunc, w_min, t_min, t_max
):
    """HxW float32 depth [m] of the TSDF surface seen by a pinhole camera at `T_world_cam`
    (K: fx, fy, cx, cy), 0 where no trusted zero crossing lies in [t_min, t_max].

    tsdf, weight: the grid's voxel buffers as (capacity, res, res, res) arrays; lookup, lo:
    from `block_lookup`; trunc: the truncation distance [m]. Rays are parametrised by depth
    (direction with z = 1 in the camera), as Open3D's."""
    out = np.zeros((height, width), np.float32)
    block = voxel * res
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    for a in range(3):
        box_lo[a] = lo[a] * block
        box_hi[a] = (lo[a] + lookup.shape[a]) * block
    o = T_world_cam[:3, 3].copy()
    R = T_world_cam[:3, :3]
    d = np.empty(3)
    for v in range(height):
        for u in range(width):
            xc, yc = (u - K[2]) / K[0], (v - K[3]) / K[1]
            for a in range(3):
                d[a] = R[a, 0] * xc + R[a, 1] * yc + R[a, 2]
            t0, t1 = _entry_exit(o, d, box_lo, box_hi, t_min, t_max)
            if t0 < t1:
                out[v, u] = _march(tsdf, weight, lookup, lo, o, d, t0, t1, voxel, res, trunc, w_min)
    return out
