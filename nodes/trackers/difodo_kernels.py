"""DIFODO's per-pixel work as numba kernels: depth pyramid, warp, range-flow normal equations.

Every kernel is compiled once and cached on disk (`cache=True`: next to this module, or in
numba's user cache dir / NUMBA_CACHE_DIR when the package directory is read-only), so only
the first run after an install or an edit pays the compilation (about 20 s here).

The kernels are serial: their sums run in one fixed order, so the same frames give the same
trajectory bit for bit. Indexing is bounds-safe by construction (tests/test_difodo.py runs
them with NUMBA_BOUNDSCHECK=1): a warped coordinate is checked after its rounding to the
float32 it is stored as, and every level smaller than 3x3 pixels yields an empty system.
"""

from __future__ import annotations

import math
import pickle

import numba
import numpy as np

KZ2 = 8.122e-12  # depth noise: sigma_Z = 1.425e-5 Z^2 / 5 (Kinect), squared
KDUV = 20e-5  # linearisation error weight of first derivatives (u, v and t)
K2DT = 5e-6  # ... of the temporal change of spatial derivatives
K2DUV = 5e-6  # ... of second spatial derivatives
MIN_SPLAT_WEIGHT = 0.5  # warped pixels with less bilinear splat weight are holes
# Strict IEEE arithmetic. With fastmath ({"nsz", "arcp", "contract", "afn", "reassoc"}) a
# process that compiled these kernels tracked redkitchen-50 to another trajectory than one
# that loaded them from the cache (model tracker ATE 5.518497 against 5.513456 mm), so a run
# depended on whether it was the first (tests/test_difodo.py, compiled against cached). Strict:
# both 5.517102 mm; DIFODO at 640x480 9.4-9.9 against 9.2-9.4 ms of CPU a frame (load 7-8);
# without reassoc and contract alone the same. ('nnan'/'ninf' were never on: they would let
# LLVM drop the checks that keep a NaN or infinite warped coordinate from becoming an index.)
FASTMATH = False


# --- depth pyramid ---------------------------------------------------------------------------
@numba.njit(cache=True)
def subsample_depth(depth, inv_scale, step, max_depth):  # pragma: no cover - compiled
    """Depth in metres of every `step`-th pixel; 0 where invalid (<= 0, NaN) or beyond `max_depth`."""
    rows, cols = depth.shape[0] // step, depth.shape[1] // step
    out = np.empty((rows, cols), np.float32)
    for v in range(rows):
        for u in range(cols):
            z = np.float32(depth[v * step, u * step] * inv_scale)
            out[v, u] = z if z > 0.0 and z < max_depth else np.float32(0.0)
    return out


@numba.njit(cache=True)
def pyramid_down(fine, mask, max_diff):  # pragma: no cover - compiled
    """Half-resolution depth: 5x5 Gaussian over neighbours within `max_diff` of the centre.

    Coarse pixel (v, u) sits on fine pixel (2v, 2u), so intrinsics halve exactly. A hole at
    the centre takes the nearest valid depth in the window (keeps thin structures).
    """
    rf, cf = fine.shape
    rows, cols = rf // 2, cf // 2
    out = np.zeros((rows, cols), np.float32)
    for v in range(rows):
        for u in range(cols):
            v2, u2 = 2 * v, 2 * u
            dc = fine[v2, u2]
            if dc > 0.0:
                s = np.float32(0.0)
                w = np.float32(0.0)
                for k in range(-2, 3):
                    vv = v2 + k
                    if vv < 0 or vv >= rf:
                        continue
                    for m in range(-2, 3):
                        uu = u2 + m
                        if uu < 0 or uu >= cf:
                            continue
                        d = fine[vv, uu]
                        diff = abs(d - dc)
                        if diff < max_diff:
                            aw = mask[k + 2, m + 2] * (max_diff - diff)
                            w += aw
                            s += aw * d
                out[v, u] = s / w
            else:
                best = np.float32(np.inf)
                for k in range(-2, 3):
                    vv = v2 + k
                    if vv < 0 or vv >= rf:
                        continue
                    for m in range(-2, 3):
                        uu = u2 + m
                        if uu < 0 or uu >= cf:
                            continue
                        d = fine[vv, uu]
                        if d > 0.0 and d < best:
                            best = d
                out[v, u] = best if best < np.inf else np.float32(0.0)
    return out


# --- warp -----------------------------------------------------------------------------------
@numba.njit(cache=True, fastmath=FASTMATH)
def _project(depth, T, new_k, old_k):  # pragma: no cover - compiled
    """Where each pixel of `depth` lands in the previous view: (u, v, z) per pixel, z < 0: nowhere.

    A point is kept if any pixel of its 2x2 splat cell is in the image: u in (-1, cols),
    v in (-1, rows), tested on the float32 value that is stored and later indexed with
    (a float64 u just below cols - 1 rounds up to cols - 1 in float32; testing the float64
    value and splatting onto u + 1 wrote past the end of the last row: the segfaults on
    real 640x480 frames). NaN fails every comparison and is skipped.
    """
    rows, cols = depth.shape
    n = rows * cols
    uws = np.zeros(n, np.float32)
    vws = np.zeros(n, np.float32)
    zws = np.full(n, np.float32(-1.0), np.float32)
    ifx, ify = 1.0 / new_k[0], 1.0 / new_k[1]
    for v in range(rows):
        y0 = (v - new_k[3]) * ify
        for u in range(cols):
            z = depth[v, u]
            if not z > 0.0:
                continue
            x = (u - new_k[2]) * ifx * z
            y = y0 * z
            zw = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
            if not zw > 0.0:
                continue
            izw = 1.0 / zw
            uw = np.float32(
                old_k[0] * (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]) * izw + old_k[2]
            )
            vw = np.float32(
                old_k[1] * (T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]) * izw + old_k[3]
            )
            if uw > -1.0 and vw > -1.0 and uw < cols and vw < rows:
                i = v * cols + u
                uws[i], vws[i], zws[i] = uw, vw, np.float32(zw)
    return uws, vws, zws


@numba.njit(cache=True, fastmath=FASTMATH)
def _cell(uw, vw):  # pragma: no cover - compiled
    """Top-left pixel (v, u) of a warped point's 2x2 splat cell and its offsets in it.

    floor, not int(): int() truncates -0.5 to 0, the wrong cell for a point left of the
    image. Corner c (0-3) is (v + c // 2, u + c % 2); it may lie outside the image.
    """
    ul, vt = math.floor(uw), math.floor(vw)
    return int(vt), int(ul), uw - np.float32(ul), vw - np.float32(vt)


@numba.njit(cache=True, fastmath=FASTMATH)
def _visible_depth(uws, vws, zws, shape, tol_k):  # pragma: no cover - compiled
    """Per pixel, the farthest depth still visible: nearest landing point + tolerance."""
    zmax = np.full(shape, np.float32(1e18), np.float32)
    for i in range(zws.size):
        zw = zws[i]
        if zw <= 0.0:
            continue
        vt, ul, _, _ = _cell(uws[i], vws[i])
        for c in range(4):
            v, u = vt + c // 2, ul + c % 2
            if v >= 0 and u >= 0 and v < shape[0] and u < shape[1]:
                zmax[v, u] = min(zmax[v, u], zw)
    for v in range(shape[0]):
        for u in range(shape[1]):
            zm = zmax[v, u]
            zmax[v, u] = zm + tol_k * zm * zm
    return zmax


@numba.njit(cache=True, fastmath=FASTMATH)
def warp_depth(depth, T, new_k, old_k, occlusion_slope):  # pragma: no cover - compiled
    """The new depth image seen from the previous view (T: new camera -> previous camera).

    Each moved point is splatted bilinearly onto its 4 neighbouring pixels, and each pixel
    takes the weighted mean. Unlike MRPT (flatter splat weights, every point averaged in):
    a point more than `occlusion_slope` pixel footprints (z^2 / f: the depth step of a
    45-degree surface across one pixel) behind the nearest point landing on a pixel is
    occluded there and skipped (0 disables), and pixels collecting less than
    MIN_SPLAT_WEIGHT are left empty rather than extrapolated from distant points (both
    measured to lower the frame-to-frame error on real and synthetic frames).
    `new_k`/`old_k`: (fx, fy, cx, cy) of the new and previous frame at this level.
    """
    shape = depth.shape
    uws, vws, zws = _project(depth, T, new_k, old_k)
    if occlusion_slope > 0.0:
        zmax = _visible_depth(uws, vws, zws, shape, np.float32(occlusion_slope / old_k[0]))
    else:
        zmax = np.full(shape, np.float32(1e18), np.float32)
    acc = np.zeros(shape, np.float32)
    wsum = np.zeros(shape, np.float32)
    one = np.float32(1.0)
    for i in range(zws.size):
        zw = zws[i]
        if zw <= 0.0:
            continue
        vt, ul, a, b = _cell(uws[i], vws[i])
        for c in range(4):
            v, u = vt + c // 2, ul + c % 2
            if v < 0 or u < 0 or v >= shape[0] or u >= shape[1] or zw > zmax[v, u]:
                continue
            w = (a if c % 2 else one - a) * (b if c // 2 else one - b)
            acc[v, u] += w * zw
            wsum[v, u] += w
    out = np.zeros(shape, np.float32)
    for v in range(shape[0]):
        for u in range(shape[1]):
            if wsum[v, u] > MIN_SPLAT_WEIGHT:
                out[v, u] = acc[v, u] / wsum[v, u]
    return out


# --- range-flow normal equations --------------------------------------------------------------
@numba.njit(cache=True)
def _mean_depth(z_old, z_new):  # pragma: no cover - compiled
    """Mean of old and warped depth; 0 where not both are valid."""
    z = np.zeros(z_old.shape, np.float32)
    for v in range(z_old.shape[0]):
        for u in range(z_old.shape[1]):
            a = z_old[v, u]
            b = z_new[v, u]
            if a > 0.0 and b > 0.0:
                z[v, u] = np.float32(0.5) * (a + b)
    return z


@numba.njit(cache=True, fastmath=FASTMATH)
def _depth_gradient(z, k):  # pragma: no cover - compiled
    """Z_u and Z_v of an image of at least 2x2 pixels.

    Each one-sided difference is weighted by the other side's 3-D length (the shorter,
    better connected side dominates; MRPT's "connectivity").
    """
    rows, cols = z.shape
    ifx, ify = np.float32(1.0 / k[0]), np.float32(1.0 / k[1])
    cx, cy = np.float32(k[2]), np.float32(k[3])
    rx = np.ones((rows, cols), np.float32)
    ry = np.ones((rows, cols), np.float32)
    for v in range(rows):
        yv = (np.float32(v) - cy) * ify
        yv1 = (np.float32(v + 1) - cy) * ify
        for u in range(cols):
            zc = z[v, u]
            if zc == 0.0:
                continue
            xu = (np.float32(u) - cx) * ifx
            if u < cols - 1:
                zr = z[v, u + 1]
                rx[v, u] = math.sqrt(((xu + ifx) * zr - xu * zc) ** 2 + (zr - zc) ** 2)
            if v < rows - 1:
                zd = z[v + 1, u]
                ry[v, u] = math.sqrt((yv1 * zd - yv * zc) ** 2 + (zd - zc) ** 2)
    du = np.zeros((rows, cols), np.float32)
    dv = np.zeros((rows, cols), np.float32)
    for v in range(rows):
        for u in range(1, cols - 1):
            if z[v, u] != 0.0:
                l, r = rx[v, u - 1], rx[v, u]
                du[v, u] = (l * (z[v, u + 1] - z[v, u]) + r * (z[v, u] - z[v, u - 1])) / (l + r)
        du[v, 0] = du[v, 1]
        du[v, cols - 1] = du[v, cols - 2]
    for v in range(1, rows - 1):
        for u in range(cols):
            if z[v, u] != 0.0:
                t, b = ry[v - 1, u], ry[v, u]
                dv[v, u] = (t * (z[v + 1, u] - z[v, u]) + b * (z[v, u] - z[v - 1, u])) / (t + b)
    dv[0, :] = dv[1, :]
    dv[rows - 1, :] = dv[rows - 2, :]
    return du, dv


@numba.njit(cache=True, fastmath=FASTMATH)
def _pixel_weight(zz, x, y, fx, fy, xi, fps2, d):  # pragma: no cover - compiled
    """Inverse standard deviation of one pixel's range-flow equation.

    `xi`: the twist still expected (tuple); `d`: the pixel's (Z_t, Z_u, Z_v, change of Z_u
    and Z_v between the images, Z_uu, Z_vv, Z_vu). Scalars only: array arguments would cost
    reference counting per pixel.

    Measurement error: depth noise through Z_t (two samples) and Z_u, Z_v (central
    differences), the latter scaled by the pixel flow still expected here. Linearisation
    error: large first and second derivatives, and spatial derivatives that change between
    the two images, make the linear model unsafe.
    """
    inv_z = 1.0 / zz
    vx, vy, vz, wx, wy, wz = xi
    zt, zu, zv, dut, dvt, duu, dvv, dvu = d
    px = -vx - wy * zz + wz * y
    py = -vy - wz * x + wx * zz
    pz = -vz - wx * y + wy * x
    flow_u = fx * (px - x * pz * inv_z) * inv_z
    flow_v = fy * (py - y * pz * inv_z) * inv_z
    err_m = KZ2 * zz * zz * zz * zz * fps2 * (1.0 + 0.25 * (flow_u * flow_u + flow_v * flow_v))
    err_l = (
        KDUV * (zt * zt + zu * zu + zv * zv)
        + K2DT * (dut * dut + dvt * dvt)
        + K2DUV * (duu * duu + dvv * dvv + dvu * dvu)
    )
    return 1.0 / math.sqrt(err_m + err_l)


@numba.njit(cache=True, fastmath=FASTMATH)
def normal_equations(z_old, z_new, k, xi_res, fps):  # pragma: no cover - compiled
    """The weighted range-flow system of one level: (AtA 6x6, Atb 6, btb, sum w^2, n).

    `z_old` is the previous depth, `z_new` the new one warped into the previous view, `k`
    (fx, fy, cx, cy) of that view, `xi_res` the twist still expected at this level (for the
    measurement-error weight), `fps` the nominal rate of the noise model. Unknowns are the
    per-frame twist (vx vy vz wx wy wz) of the camera from old to new, optical frame.
    A level under 3x3 pixels has no interior pixel: an empty system (n = 0).
    The sums run in one fixed order over a 7x7 augmented matrix [A b]^T [A b].
    """
    rows, cols = z_old.shape
    m = np.zeros((7, 7))
    wsum = 0.0
    n = 0
    if rows < 3 or cols < 3:
        return m[:6, :6].copy(), m[:6, 6].copy(), 0.0, wsum, n
    fx, fy, cx, cy = k[0], k[1], k[2], k[3]
    z = _mean_depth(z_old, z_new)
    du, dv = _depth_gradient(z, k)
    r = np.empty(7)
    fps2 = fps * fps
    xi = (xi_res[0], xi_res[1], xi_res[2], xi_res[3], xi_res[4], xi_res[5])
    for v in range(1, rows - 1):
        for u in range(1, cols - 1):
            if z[v, u] == 0.0:
                continue
            zz = np.float64(z[v, u])
            inv_z = 1.0 / zz
            x = (u - cx) * zz / fx
            y = (v - cy) * zz / fy
            d = (
                np.float64(z_new[v, u] - z_old[v, u]),
                np.float64(du[v, u]),
                np.float64(dv[v, u]),
                (z_old[v, u + 1] - z_old[v, u - 1]) - (z_new[v, u + 1] - z_new[v, u - 1]),
                (z_old[v + 1, u] - z_old[v - 1, u]) - (z_new[v + 1, u] - z_new[v - 1, u]),
                du[v, u + 1] - du[v, u - 1],
                dv[v + 1, u] - dv[v - 1, u],
                dv[v, u + 1] - dv[v, u - 1],
            )
            w = _pixel_weight(zz, x, y, fx, fy, xi, fps2, d)
            gu = du[v, u] * fx * inv_z
            gv = dv[v, u] * fy * inv_z
            r[0] = -gu * w
            r[1] = -gv * w
            r[2] = (1.0 + (gu * x + gv * y) * inv_z) * w
            r[3] = (gu * x * y * inv_z + gv * (zz + y * y * inv_z) + y) * w
            r[4] = (-gu * (zz + x * x * inv_z) - gv * x * y * inv_z - x) * w
            r[5] = (gu * y - gv * x) * w
            r[6] = -(z_new[v, u] - z_old[v, u]) * w
            for i in range(7):
                for j in range(i, 7):
                    m[i, j] += r[i] * r[j]
            wsum += w * w
            n += 1
    for i in range(7):
        for j in range(i):
            m[i, j] = m[j, i]
    return m[:6, :6].copy(), m[:6, 6].copy(), m[6, 6], wsum, n


# --- SE(3) ------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _hat(w):  # pragma: no cover - compiled
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@numba.njit(cache=True)
def se3_exp(xi):  # pragma: no cover - compiled
    """4x4 transform of a twist (vx vy vz wx wy wz): `se3.exp` without scipy's overhead."""
    W = _hat(xi[3:])
    W2 = W @ W
    theta = math.sqrt(xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5])
    if theta < 1e-6:
        a, b, c = 1.0, 0.5, 1.0 / 6.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta**2
        c = (theta - math.sin(theta)) / theta**3
    T = np.eye(4)
    T[:3, :3] += a * W + b * W2
    T[:3, 3] = (np.eye(3) + b * W + c * W2) @ xi[:3]
    return T


@numba.njit(cache=True)
def se3_log(T):  # pragma: no cover - compiled
    """Twist (vx vy vz wx wy wz) of a 4x4 transform, inverse of `se3_exp` (angles < pi)."""
    R = T[:3, :3]
    c = min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    theta = math.acos(c)
    f = 0.5 if theta < 1e-6 else theta / (2.0 * math.sin(theta))
    w = f * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    W = _hat(w)
    if theta < 1e-6:
        k = 1.0 / 12.0
    else:
        k = (1.0 - theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta)))) / theta**2
    out = np.empty(6)
    out[:3] = (np.eye(3) - 0.5 * W + k * (W @ W)) @ T[:3, 3].copy()
    out[3:] = w
    return out


# --- the disk cache ------------------------------------------------------------------------------
ENTRY_KERNELS = (subsample_depth, pyramid_down, warp_depth, normal_equations, se3_exp, se3_log)


def uncached_kernels() -> list[str]:
    """The entry kernels without a fresh on-disk cache: those the first call will compile.

    Reads numba's cache index (missing, or stale after an edit of this file: empty); numba
    has no public call for this, so a numba without these internals reports none.
    """
    missing = []
    for kernel in ENTRY_KERNELS:
        try:
            fresh = kernel._cache._cache_file._load_index()
        except AttributeError:
            continue
        except (OSError, EOFError, ValueError, pickle.UnpicklingError):
            fresh = {}  # unreadable: numba recompiles and rewrites it
        if not fresh:
            missing.append(kernel.__name__)
    return missing
