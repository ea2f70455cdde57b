"""Depth-only ray casting of a voxel-block TSDF (numba): the model view a tracker aligns to.

Open3D's CPU ray caster (`VoxelBlockGrid.ray_cast`, 0.20) copies its whole block hash map at
every call (`*TBBHashBackend::GetImpl()`), so its cost grows with the map, not with the image:
on redkitchen-50 at 5 mm voxels a 160x120 ray cast took 42 ms CPU, about 30 ms of it the copy
of 17,662 blocks. This kernel marches rays as Open3D's do (a missing block skipped by its
length, steps of TSDF x truncation, at least a voxel), through a dense lookup of only the
blocks searched, built per call from Open3D's own `HashMap.find`; the voxels are read in
place (zero-copy views of the grid's buffers). Rays start where they enter the box of the
searched blocks, not at Open3D's per-tile range, so samples fall elsewhere by a fraction of a
voxel (tests/test_model_tracker.py compares the two renderings). 42 ms became 22 ms there; at
640x480, 257 ms became 156 ms. Depth only: all a tracker needs. (Refining the crossing on the
trilinear TSDF cost 2-3x the time of the whole ray cast here and moved no ATE: not done.)

`integrate` is Open3D's integration kernel, written the same way (1.2-1.6x faster per frame on
the same blocks: 62 against 76 ms depth only, 76 against 123 ms with colour, redkitchen-50).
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


@numba.njit(cache=True)
def integrate(  # pragma: no cover - compiled
    tsdf,
    weight,
    color,
    keys,
    bufs,
    depth,
    image,
    K,
    Kc,
    T_cam_world,
    depth_scale,
    voxel,
    trunc,
    depth_max,
):
    """Fuse one depth image (and `image`, colour, if `color` has room for it) into the
    voxels of the blocks `keys` (at buffer indices `bufs`), as Open3D's integration kernel:
    each voxel projects to the pixel holding it (truncated), its TSDF and colour become the
    running average; `T_cam_world` maps world to camera, K and Kc are fx, fy, cx, cy.

    Per block row, the voxels' camera coordinates are stepped along x instead of transformed
    one by one. In float64 where Open3D computes in float32: over 20 redkitchen-50 frames 2.5 %
    of the voxels ended with another value (a projection on a pixel border): TSDF by up to 1,
    weight by up to 2."""
    res = tsdf.shape[1]
    h, w = depth.shape
    R, tr = T_cam_world[:3, :3], T_cam_world[:3, 3]
    with_color = color.shape[0] > 0
    for i in range(keys.shape[0]):
        buf = bufs[i]
        for z in range(res):
            for y in range(res):
                gx, gy, gz = keys[i, 0] * res, keys[i, 1] * res + y, keys[i, 2] * res + z
                cx0 = (R[0, 0] * gx + R[0, 1] * gy + R[0, 2] * gz) * voxel + tr[0]
                cy0 = (R[1, 0] * gx + R[1, 1] * gy + R[1, 2] * gz) * voxel + tr[1]
                cz0 = (R[2, 0] * gx + R[2, 1] * gy + R[2, 2] * gz) * voxel + tr[2]
                for x in range(res):
                    xc = cx0 + R[0, 0] * voxel * x
                    yc = cy0 + R[1, 0] * voxel * x
                    zc = cz0 + R[2, 0] * voxel * x
                    if zc <= 0:
                        continue
                    u = K[0] * xc / zc + K[2]
                    v = K[1] * yc / zc + K[3]
                    if not (u >= 0 and v >= 0 and u <= w - 1 and v <= h - 1):
                        continue
                    ui, vi = int(u), int(v)
                    d = depth[vi, ui] / depth_scale
                    sdf = d - zc
                    if d <= 0 or d > depth_max or sdf < -trunc:
                        continue
                    sdf = min(sdf, trunc) / trunc
                    wv = np.float32(weight[buf, z, y, x])
                    inv = np.float32(1.0) / (wv + np.float32(1.0))
                    tsdf[buf, z, y, x] = (wv * tsdf[buf, z, y, x] + sdf) * inv
                    if with_color:
                        xn, yn = (ui - K[2]) / K[0], (vi - K[3]) / K[1]
                        uc, vc = Kc[0] * xn + Kc[2], Kc[1] * yn + Kc[3]
                        hc, wc = image.shape[0], image.shape[1]
                        if uc >= 0 and vc >= 0 and uc <= wc - 1 and vc <= hc - 1:
                            uc_i, vc_i = int(np.floor(uc + 0.5)), int(np.floor(vc + 0.5))  # C round
                            for c in range(3):
                                color[buf, z, y, x, c] = (
                                    wv * color[buf, z, y, x, c] + image[vc_i, uc_i, c]
                                ) * inv
                    weight[buf, z, y, x] = wv + np.float32(1.0)
