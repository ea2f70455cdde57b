"""DIFODO: dense depth-only visual odometry from the range-flow constraint.

Our implementation of Jaimez & Gonzalez-Jimenez, "Fast visual odometry for 3-D range
sensors" (IEEE T-RO 31(4), 2015), the thesis's tracker (4.3), following the structure of
MRPT's `CDifodo` but in the optical camera frame and with the frame's real intrinsics
(fx, fy, cx, cy scaled per pyramid level) instead of a field of view around a centred
principal point.

Per frame: a depth pyramid (depth-aware Gaussian downsampling); then coarse to fine, at each
level: warp the new depth image into the previous view with the motion estimated so far,
average old and warped depth, take depth derivatives along u, v (weighted by the 3-D
distance to each neighbour) and t, and solve the range-flow constraint

    Z_t + Z_u * du/dt + Z_v * dv/dt = dZ/dt

for the camera twist by weighted least squares, each pixel weighted by the inverse of its
measurement (depth noise ~ Z^2) plus linearisation (first and second derivatives) error.
Each level's solution is blended with the previous frame's velocity in the eigenbasis of its
covariance (poorly constrained directions keep the previous velocity), then composed.
The per-pixel work is in numba kernels; the 6x6 algebra is numpy.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydantic import Field

from rvdslam.nodes.lib.messages import RGBDFrame
from rvdslam.nodes.trackers.base import Motion, Tracker, TrackerParams

NOMINAL_FPS = 30.0  # frame rate the paper's noise constants were tuned at [Hz]
MAX_DEPTH_DIFF = 0.1  # neighbours further than this in depth are not averaged [m]
KZ2 = 8.122e-12  # depth noise: sigma_Z = 1.425e-5 Z^2 / 5 (Kinect), squared
KDUV = 20e-5  # linearisation error weight of first derivatives (u, v and t)
K2DT = 5e-6  # ... of the temporal change of spatial derivatives
K2DUV = 5e-6  # ... of second spatial derivatives
LOST_PATIENCE = 5  # lost frames in a row after which the newest frame becomes the reference
MIN_LEVEL_POINTS = 12  # fewer usable pixels on a coarse level: skip it (2 per unknown)
MIN_SPLAT_WEIGHT = 0.5  # warped pixels with less bilinear splat weight are holes
_GAUSS5 = np.outer([1.0, 4.0, 6.0, 4.0, 1.0], [1.0, 4.0, 6.0, 4.0, 1.0]).astype(np.float32) / 256


# --- numba kernels (per-pixel work) -----------------------------------------------------------
@numba.njit(cache=True)
def subsample_depth(depth, inv_scale, step, max_depth):  # pragma: no cover - compiled
    """Depth in metres of every `step`-th pixel; 0 where invalid or beyond `max_depth`."""
    rows, cols = depth.shape[0] // step, depth.shape[1] // step
    out = np.empty((rows, cols), np.float32)
    for v in range(rows):
        for u in range(cols):
            z = np.float32(depth[v * step, u * step] * inv_scale)
            out[v, u] = z if z < max_depth else np.float32(0.0)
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


@numba.njit(cache=True, fastmath=True)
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
    rows, cols = depth.shape
    n = rows * cols
    uws = np.empty(n, np.float32)
    vws = np.empty(n, np.float32)
    zws = np.empty(n, np.float32)
    ifx, ify = 1.0 / new_k[0], 1.0 / new_k[1]
    for v in range(rows):
        y0 = (v - new_k[3]) * ify
        for u in range(cols):
            i = v * cols + u
            zws[i] = -1.0
            z = depth[v, u]
            if z <= 0.0:
                continue
            x = (u - new_k[2]) * ifx * z
            y = y0 * z
            zw = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
            if zw <= 0.0:
                continue
            izw = 1.0 / zw
            uw = old_k[0] * (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]) * izw + old_k[2]
            vw = old_k[1] * (T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]) * izw + old_k[3]
            if uw < 0.0 or vw < 0.0 or uw >= cols - 1 or vw >= rows - 1:
                continue
            uws[i], vws[i], zws[i] = uw, vw, zw

    # Per pixel, the farthest depth still visible: nearest landing point + tolerance.
    zmax = np.full((rows, cols), np.float32(1e18), np.float32)
    if occlusion_slope > 0.0:
        for i in range(n):
            zw = zws[i]
            if zw <= 0.0:
                continue
            ul, vt = int(uws[i]), int(vws[i])
            zmax[vt, ul] = min(zmax[vt, ul], zw)
            zmax[vt, ul + 1] = min(zmax[vt, ul + 1], zw)
            zmax[vt + 1, ul] = min(zmax[vt + 1, ul], zw)
            zmax[vt + 1, ul + 1] = min(zmax[vt + 1, ul + 1], zw)
        tol_k = np.float32(occlusion_slope / old_k[0])
        for v in range(rows):
            for u in range(cols):
                zm = zmax[v, u]
                zmax[v, u] = zm + tol_k * zm * zm

    acc = np.zeros((rows, cols), np.float32)
    wsum = np.zeros((rows, cols), np.float32)
    one = np.float32(1.0)
    for i in range(n):
        zw = zws[i]
        if zw <= 0.0:
            continue
        ul, vt = int(uws[i]), int(vws[i])
        a = uws[i] - np.float32(ul)
        b = vws[i] - np.float32(vt)
        w00, w01, w10, w11 = (one - a) * (one - b), a * (one - b), (one - a) * b, a * b
        if zw <= zmax[vt, ul]:
            acc[vt, ul] += w00 * zw
            wsum[vt, ul] += w00
        if zw <= zmax[vt, ul + 1]:
            acc[vt, ul + 1] += w01 * zw
            wsum[vt, ul + 1] += w01
        if zw <= zmax[vt + 1, ul]:
            acc[vt + 1, ul] += w10 * zw
            wsum[vt + 1, ul] += w10
        if zw <= zmax[vt + 1, ul + 1]:
            acc[vt + 1, ul + 1] += w11 * zw
            wsum[vt + 1, ul + 1] += w11
    out = np.zeros((rows, cols), np.float32)
    for v in range(rows):
        for u in range(cols):
            if wsum[v, u] > MIN_SPLAT_WEIGHT:
                out[v, u] = acc[v, u] / wsum[v, u]
    return out


@numba.njit(cache=True, fastmath=True)
def normal_equations(z_old, z_new, k, xi_res, fps):  # pragma: no cover - compiled
    """The weighted range-flow system of one level: (AtA 6x6, Atb 6, btb, sum w^2, n).

    `z_old` is the previous depth, `z_new` the new one warped into the previous view, `k`
    (fx, fy, cx, cy) of that view, `xi_res` the twist still expected at this level (for the
    measurement-error weight), `fps` the nominal rate of the noise model. Unknowns are the
    per-frame twist (vx vy vz wx wy wz) of the camera from old to new, optical frame.
    """
    rows, cols = z_old.shape
    fx, fy, cx, cy = k[0], k[1], k[2], k[3]
    ifx, ify = np.float32(1.0 / fx), np.float32(1.0 / fy)
    z = np.zeros((rows, cols), np.float32)  # mean of old and warped depth; 0: not both valid
    for v in range(rows):
        for u in range(cols):
            a = z_old[v, u]
            b = z_new[v, u]
            if a > 0.0 and b > 0.0:
                z[v, u] = np.float32(0.5) * (a + b)

    # Spatial derivatives, each one-sided difference weighted by the other side's 3-D length
    # (the shorter, better connected side dominates; MRPT's "connectivity").
    rx = np.ones((rows, cols), np.float32)
    ry = np.ones((rows, cols), np.float32)
    for v in range(rows):
        yv = (np.float32(v) - np.float32(cy)) * ify
        yv1 = (np.float32(v + 1) - np.float32(cy)) * ify
        for u in range(cols):
            zc = z[v, u]
            if zc == 0.0:
                continue
            xu = (np.float32(u) - np.float32(cx)) * ifx
            if u < cols - 1:
                zr = z[v, u + 1]
                dx = (xu + ifx) * zr - xu * zc
                dz = zr - zc
                rx[v, u] = math.sqrt(dx * dx + dz * dz)
            if v < rows - 1:
                zd = z[v + 1, u]
                dy = yv1 * zd - yv * zc
                dz = zd - zc
                ry[v, u] = math.sqrt(dy * dy + dz * dz)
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

    # Accumulators in scalars (kept in registers): AtA upper triangle, Atb, btb.
    a00 = 0.0
    a01 = 0.0
    a02 = 0.0
    a03 = 0.0
    a04 = 0.0
    a05 = 0.0
    a11 = 0.0
    a12 = 0.0
    a13 = 0.0
    a14 = 0.0
    a15 = 0.0
    a22 = 0.0
    a23 = 0.0
    a24 = 0.0
    a25 = 0.0
    a33 = 0.0
    a34 = 0.0
    a35 = 0.0
    a44 = 0.0
    a45 = 0.0
    a55 = 0.0
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    b3 = 0.0
    b4 = 0.0
    b5 = 0.0
    bb = 0.0
    wsum = 0.0
    n = 0
    vx, vy, vz, wx, wy, wz = xi_res[0], xi_res[1], xi_res[2], xi_res[3], xi_res[4], xi_res[5]
    fps2 = fps * fps
    for v in range(1, rows - 1):
        for u in range(1, cols - 1):
            if z[v, u] == 0.0:
                continue
            zz = np.float64(z[v, u])
            inv_z = 1.0 / zz
            x = (u - cx) * zz / fx
            y = (v - cy) * zz / fy
            zt = np.float64(z_new[v, u] - z_old[v, u])
            zu = np.float64(du[v, u])
            zv = np.float64(dv[v, u])

            # Measurement error: depth noise through Z_t (two samples) and Z_u, Z_v (central
            # differences), the latter scaled by the pixel flow still expected here.
            px = -vx - wy * zz + wz * y
            py = -vy - wz * x + wx * zz
            pz = -vz - wx * y + wy * x
            flow_u = fx * (px - x * pz * inv_z) * inv_z
            flow_v = fy * (py - y * pz * inv_z) * inv_z
            z4 = zz * zz * zz * zz
            err_m = KZ2 * z4 * fps2 * (1.0 + 0.25 * (flow_u * flow_u + flow_v * flow_v))

            # Linearisation error: large first and second derivatives, and spatial
            # derivatives that change between the two images, make the linear model unsafe.
            dut = (z_old[v, u + 1] - z_old[v, u - 1]) - (z_new[v, u + 1] - z_new[v, u - 1])
            dvt = (z_old[v + 1, u] - z_old[v - 1, u]) - (z_new[v + 1, u] - z_new[v - 1, u])
            duu = du[v, u + 1] - du[v, u - 1]
            dvv = dv[v + 1, u] - dv[v - 1, u]
            dvu = dv[v, u + 1] - dv[v, u - 1]
            err_l = (
                KDUV * (zt * zt + zu * zu + zv * zv)
                + K2DT * (dut * dut + dvt * dvt)
                + K2DUV * (duu * duu + dvv * dvv + dvu * dvu)
            )
            w = 1.0 / math.sqrt(err_m + err_l)

            gu = zu * fx * inv_z
            gv = zv * fy * inv_z
            r0 = -gu * w
            r1 = -gv * w
            r2 = (1.0 + (gu * x + gv * y) * inv_z) * w
            r3 = (gu * x * y * inv_z + gv * (zz + y * y * inv_z) + y) * w
            r4 = (-gu * (zz + x * x * inv_z) - gv * x * y * inv_z - x) * w
            r5 = (gu * y - gv * x) * w
            b = -zt * w
            a00 += r0 * r0
            a01 += r0 * r1
            a02 += r0 * r2
            a03 += r0 * r3
            a04 += r0 * r4
            a05 += r0 * r5
            a11 += r1 * r1
            a12 += r1 * r2
            a13 += r1 * r3
            a14 += r1 * r4
            a15 += r1 * r5
            a22 += r2 * r2
            a23 += r2 * r3
            a24 += r2 * r4
            a25 += r2 * r5
            a33 += r3 * r3
            a34 += r3 * r4
            a35 += r3 * r5
            a44 += r4 * r4
            a45 += r4 * r5
            a55 += r5 * r5
            b0 += r0 * b
            b1 += r1 * b
            b2 += r2 * b
            b3 += r3 * b
            b4 += r4 * b
            b5 += r5 * b
            bb += b * b
            wsum += w * w
            n += 1
    ata = np.array(
        [
            [a00, a01, a02, a03, a04, a05],
            [a01, a11, a12, a13, a14, a15],
            [a02, a12, a22, a23, a24, a25],
            [a03, a13, a23, a33, a34, a35],
            [a04, a14, a24, a34, a44, a45],
            [a05, a15, a25, a35, a45, a55],
        ]
    )
    atb = np.array([b0, b1, b2, b3, b4, b5])
    btb = bb
    return ata, atb, btb, wsum, n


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


# --- the node ---------------------------------------------------------------------------------
class DifodoParams(TrackerParams):
    downsample: int = Field(
        1,
        ge=1,
        le=8,
        description="take every n-th pixel before the pyramid (2: 640x480 -> 320x240) [px]",
    )
    ctf_levels: int = Field(4, ge=1, le=8, description="coarse-to-fine pyramid levels solved [1]")
    max_depth: float = Field(5.0, gt=0, description="depth beyond which pixels are ignored [m]")
    previous_speed_const_weight: float = Field(
        0.05, ge=0, le=10, description="velocity filter: constant weight of the previous speed [1]"
    )
    previous_speed_eig_weight: float = Field(
        0.5,
        ge=0,
        le=100,
        description="velocity filter: weight of the previous speed times covariance eigenvalue [1]",
    )
    occlusion_slope: float = Field(
        4.0,
        ge=0,
        le=100,
        description="warp: occluded if this many pixel footprints behind the nearest, 0 off [1]",
    )
    min_valid_points: int = Field(
        100,
        ge=7,
        description="fewest usable pixels at the finest level, else tracking is lost [px]",
    )
    max_condition: float = Field(
        1e8, gt=1, description="normal-matrix condition above which tracking is lost [1]"
    )  # real Kinect frames: < 200; a perfect plane: infinite


class Difodo(Tracker):
    """DIFODO dense depth odometry (Jaimez 2015): range flow, coarse to fine, numba kernels."""

    Params = DifodoParams

    def setup(self) -> None:
        super().setup()
        self._old: list[np.ndarray] | None = None  # last tracked frame's pyramid, finest first
        self._old_k: list[np.ndarray] = []
        self._new: tuple[list[np.ndarray], list[np.ndarray]] | None = None  # this frame's
        self._lost_run = 0  # consecutive lost frames
        self._xi_pred = np.zeros(6)  # previous per-frame twist, in the current camera frame
        self._xi_new = np.zeros(6)  # this frame's prediction for the next, if accepted
        self.last_valid_points = 0  # pixels in the last solved level's system
        self._quality_sum, self._quality_n = 0.0, 0

    # --- per frame -----------------------------------------------------------------------
    def pyramid(self, frame: RGBDFrame) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Depth per level (finest first) and (fx, fy, cx, cy) per level."""
        p = self.params
        step = p.downsample
        depth = np.ascontiguousarray(frame.depth)
        level = subsample_depth(depth, 1.0 / frame.depth_scale, step, p.max_depth)
        k = np.array([frame.fx, frame.fy, frame.cx, frame.cy], dtype=np.float64) / step
        levels, ks = [level], [k]
        for _ in range(1, p.ctf_levels):
            level = pyramid_down(level, _GAUSS5, MAX_DEPTH_DIFF)
            k = k / 2.0
            levels.append(level)
            ks.append(k)
        return levels, ks

    def estimate(self, frame: RGBDFrame) -> Motion:
        """Motion since the last tracked frame; quality = weighted RMS range-flow residual [m]."""
        new, new_k = self.pyramid(frame)
        self._new, self._xi_new = (new, new_k), np.zeros(6)
        old, old_k = self._old, self._old_k
        if np.count_nonzero(new[0]) < self.params.min_valid_points:
            return Motion(None)  # too little depth to track
        if old is None or old[0].shape != new[0].shape:
            return Motion(np.eye(4), quality=0.0, covariance=np.zeros((6, 6)))
        result = self._solve(old, old_k, new, new_k)
        if result is None:
            return Motion(None)
        T, quality, cov = result
        self._quality_sum += quality
        self._quality_n += 1
        xi = se3_log(T)
        R = T[:3, :3]
        self._xi_new = np.concatenate([R.T @ xi[:3], R.T @ xi[3:]])
        return Motion(T, quality=quality, covariance=cov)

    def after_pose(self, frame: RGBDFrame, ok: bool, motion: Motion) -> None:
        """Commit this frame as the reference if the base accepted its motion.

        A lost frame leaves the last tracked frame as the reference (the next motion is
        measured from it), until LOST_PATIENCE frames in a row are lost: then tracking
        restarts from the newest frame, so a scene that changed during the loss is picked
        up again (the motion during the loss is not recovered).
        """
        self._lost_run = 0 if ok else self._lost_run + 1
        if ok or self._old is None or self._lost_run >= LOST_PATIENCE:
            if self._new is not None and np.count_nonzero(self._new[0][0]):
                self._old, self._old_k = self._new
            self._xi_pred = self._xi_new if ok else np.zeros(6)
        else:
            self._xi_pred = np.zeros(6)
        self._new = None

    def motion_between(
        self, old: RGBDFrame, new: RGBDFrame, xi_pred: np.ndarray | None = None
    ) -> Motion:
        """Camera motion from `old` to `new` (two depth images of one camera), leaving the
        tracker's own state alone: for aligning a frame against a synthesised view."""
        old_levels, old_k = self.pyramid(old)
        new_levels, new_k = self.pyramid(new)
        saved = self._xi_pred
        self._xi_pred = np.zeros(6) if xi_pred is None else np.asarray(xi_pred, dtype=float)
        try:
            solved = self._solve(old_levels, old_k, new_levels, new_k)
        finally:
            self._xi_pred = saved
        if solved is None:
            return Motion(None, quality=float("nan"))
        T, quality, covariance = solved
        return Motion(T, quality=quality, covariance=covariance)

    def _solve(
        self,
        old: list[np.ndarray],
        old_k: list[np.ndarray],
        new: list[np.ndarray],
        new_k: list[np.ndarray],
    ) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Coarse to fine: T_prev_curr, finest-level residual [m], 6x6 per-frame covariance."""
        p = self.params
        fps = NOMINAL_FPS
        acc = np.eye(4)
        xi_acc = np.zeros(6)
        quality, cov = float("nan"), np.zeros((6, 6))
        for level in range(p.ctf_levels):
            i = p.ctf_levels - 1 - level  # pyramid index, coarsest first
            warped = (
                new[i]
                if level == 0
                else warp_depth(new[i], acc, new_k[i], old_k[i], p.occlusion_slope)
            )
            xi_res = self._xi_pred - xi_acc
            ata, atb, btb, wsum, n = normal_equations(old[i], warped, old_k[i], xi_res, fps)
            self.last_valid_points = n
            finest = i == 0
            if (
                n < (p.min_valid_points if finest else MIN_LEVEL_POINTS)
                or not np.all(np.isfinite(ata))
                or np.linalg.cond(ata) > p.max_condition
            ):
                if finest:
                    return None  # degenerate: too little depth or unobservable motion
                continue  # a coarse level of a small target: let the finer levels solve
            xi = np.linalg.solve(ata, atb)
            res2 = max(float(xi @ ata @ xi - 2.0 * xi @ atb + btb), 0.0)
            ata_inv = np.linalg.inv(ata)
            cov = ata_inv * (res2 / (n - 6.0))
            quality = math.sqrt(res2 / wsum)

            # Velocity filter in the covariance eigenbasis (as MRPT's filterLevelSolution):
            # uncertain directions lean on the previous velocity, less so at finer levels.
            lam, basis = np.linalg.eigh(cov * fps * fps)  # eigenvalues in velocity units
            decay = math.exp(-level)
            c = p.previous_speed_eig_weight * decay * lam + p.previous_speed_const_weight * decay
            kb = basis.T @ xi
            kb_old = basis.T @ xi_res
            xi_f = basis @ ((kb + c * kb_old) / (1.0 + c))
            acc = se3_exp(xi_f) @ acc
            xi_acc = se3_log(acc)
        return acc, quality, cov

    def summary(self) -> dict[str, float]:
        out = super().summary()
        if self._quality_n:
            out["mean_residual_m"] = self._quality_sum / self._quality_n
        return out
