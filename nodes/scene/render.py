"""A Kinect v2-like RGB-D renderer on Open3D's `RaycastingScene`.

The static background is cast once, at construction. Per frame: move the target's vertices,
build a fresh scene of the target alone (a few thousand triangles, BVH well under a
millisecond), one `cast_rays` call for the rays of its projected bounding box, merge with the
cached background by nearest hit (identical to casting everything through every pixel), then
vectorised numpy and one compiled (numba) pass for the sensor model:

- **colour**: flat per-facet shading, Lambert plus Blinn-Phong specular for one directional
  light and an ambient term, evaluated once per *triangle* (view direction at the facet
  centroid) and looked up per pixel - exact for directional light on flat facets and almost
  free. The target casts shadows on itself (one shadow ray per sunlit facet, in the same
  `cast_rays` call), not on the lab; colour carries no sensor noise. The presets
  (`LIGHTING`) follow the thesis's lamps; `sun_left` over-exposes on purpose. Depth does
  not depend on the lighting (the thesis saw geometry quality independent of the sun).
- **depth**: Kinect v2 axial noise after Fankhauser et al. 2015,
  ``sigma_z = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 tan^2(theta)`` mm (tan^2 in place of their
  theta^2 / (pi/2 - theta)^2, within a factor two below 75 deg), scaled up for weak near-IR
  returns (dark cloth, far, oblique); pixels lost at grazing incidence (> `grazing_deg`),
  outside 0.5-4.5 m, and at random where the return is weak; mixed ("flying") pixels with a
  depth between foreground and background at depth edges.

Rays are built here as ``((u - cx) / fx, (v - cy) / fy, 1)`` for integer pixel indices, the
convention of `rvdslam.nodes.lib.camera.backproject`, so `t_hit` is the z depth directly (the
half-pixel shift of `create_rays_pinhole` does not arise). Random numbers come from banks
drawn once from the seed and read at a per-frame offset drawn from ``(seed, frame index)``:
any frame renders the same whatever the order, and cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np
import open3d as o3d

from rvdslam.nodes.scene.mesh import MATERIALS, SceneMesh


@dataclass(frozen=True)
class Lighting:
    """One directional light (direction towards the light, camera frame) plus ambient."""

    name: str
    direction: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    ambient: tuple[float, float, float] = (0.1, 0.1, 0.1)
    exposure: float = 1.0


LIGHTING: dict[str, Lighting] = {
    # ceiling lamps above and behind the camera, a lit room
    "lab": Lighting("lab", (0.3, -0.85, -0.45), (1.0, 0.96, 0.88), 0.75, (0.30, 0.30, 0.30)),
    # artificial sun behind the sensor: hard frontal light, black surroundings
    "sun_behind": Lighting("sun_behind", (0.08, -0.12, -1.0), (1.0, 1.0, 0.97), 1.05, (0.02,) * 3),
    # sun to the left of the sensor: raking light, colour over-exposed
    "sun_left": Lighting(
        "sun_left", (-0.85, -0.15, -0.5), (1.0, 0.98, 0.92), 1.2, (0.03,) * 3, exposure=2.4
    ),
    # earth albedo lamp from below: weak, diffuse, bluish
    "earth_albedo": Lighting(
        "earth_albedo", (0.1, 0.9, -0.45), (0.55, 0.72, 1.0), 0.8, (0.04, 0.06, 0.09)
    ),
}

FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}  # fastmath, but inf/nan stay exact
MISS_COLOR = np.array([0, 0, 0], dtype=np.uint8)


@dataclass
class Rendered:
    """One rendered frame: depth in `1/depth_scale` m (0 invalid), colour RGB, labels."""

    depth: np.ndarray  # (H, W) uint16
    color: np.ndarray  # (H, W, 3) uint8 RGB
    label: np.ndarray | None = None  # (H, W) uint8: 0 miss, 1 target, 2 background
    ir: np.ndarray | None = None  # (H, W) uint16 active-IR amplitude


class Renderer:
    """Renders the target (moving) in front of the static background from a fixed camera.

    The world frame is the camera's optical frame (x right, y down, z forward), so
    `render(T_cam_target)` takes the target's pose in the camera frame.
    """

    def __init__(
        self,
        target: SceneMesh,
        background: SceneMesh | None = None,
        *,
        width: int = 512,
        height: int = 424,
        fx: float = 366.2,
        fy: float = 366.2,
        cx: float = 259.7,
        cy: float = 202.2,
        lighting: str = "lab",
        noise: bool = True,
        depth_scale: float = 1000.0,
        seed: int = 0,
        min_range: float = 0.5,
        max_range: float = 4.5,
        grazing_deg: float = 80.0,
        edge_m: float = 0.04,
        mixed_fraction: float = 0.5,
        shadows: bool = True,
        light_direction: tuple[float, float, float] | None = None,
        ir: bool = False,
    ) -> None:
        if lighting not in LIGHTING:
            raise ValueError(f"unknown lighting {lighting!r}; choose from {sorted(LIGHTING)}")
        self.w, self.h = int(width), int(height)
        self.light = LIGHTING[lighting]
        self.noise, self.seed, self.depth_scale = noise, int(seed), float(depth_scale)
        self.min_range, self.max_range = min_range, max_range
        if max_range * depth_scale >= 65535:
            raise ValueError(f"max_range {max_range} m does not fit 16 bits at scale {depth_scale}")
        self.shadows = shadows
        self.ir = ir
        # `light_direction` (towards the light, camera frame) moves the preset's sun
        ldir = np.asarray(light_direction or self.light.direction, dtype=float)
        if ldir.shape != (3,) or not np.linalg.norm(ldir) > 0:
            raise ValueError(f"light direction must be a non-zero 3-vector, got {ldir.tolist()}")
        self._ldir = ldir / np.linalg.norm(ldir)
        self.cos_grazing = float(np.cos(np.deg2rad(grazing_deg)))
        self.edge_m, self.mixed_fraction = edge_m, mixed_fraction
        self._init_rays(fx, fy, cx, cy)
        self._init_geometry(target, background)
        # random banks (normal for depth noise, uniform for drop-outs and mixing)
        rng = np.random.default_rng(self.seed)
        n = self.w * self.h
        self._gauss = rng.standard_normal(2 * n, dtype=np.float32)
        self._unif = rng.random(2 * n, dtype=np.float32)
        self._init_background(background)

    def _init_rays(self, fx: float, fy: float, cx: float, cy: float) -> None:
        """Rays through every pixel, world = camera frame."""
        u, v = np.meshgrid(np.arange(self.w, dtype=np.float32), np.arange(self.h, dtype=np.float32))
        d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
        rays = np.concatenate([np.zeros_like(d), d], axis=-1).astype(np.float32)
        self.rays = o3d.core.Tensor(rays)
        self._rays_np = rays
        self.K = (float(fx), float(fy), float(cx), float(cy))
        dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
        self._dir = np.ascontiguousarray(dn, dtype=np.float32)

    def _init_geometry(self, target: SceneMesh, background: SceneMesh | None) -> None:
        """Target vertices first (rewritten every frame), then the background; and the
        per-triangle material tables, with one extra row for "no hit"."""
        self.target = target
        self.n_tv, self.n_tt = len(target.vertices), len(target.triangles)
        parts = [target] + ([background] if background is not None else [])
        tris, offset = [], 0
        for p in parts:
            tris.append(p.triangles + offset)
            offset += len(p.vertices)
        self._verts = np.concatenate([p.vertices for p in parts]).astype(np.float32)
        self._tris = o3d.core.Tensor(np.concatenate(tris).astype(np.uint32))
        material = np.concatenate([p.material for p in parts])
        n_tris = len(material)
        self.n_tris = n_tris
        albedo = np.array([m.albedo for m in MATERIALS], dtype=np.float32)
        self._albedo = albedo[material]
        self._spec = np.array([m.specular for m in MATERIALS], np.float32)[material]
        self._shin = np.array([m.shininess for m in MATERIALS], np.float32)[material]
        ir = np.array([m.ir for m in MATERIALS], np.float32)[material]
        self._ir = np.append(ir, 1.0).astype(np.float32)
        self._label = np.append(np.where(np.arange(n_tris) < self.n_tt, 1, 2), 0).astype(np.uint8)
        self._lut32 = np.zeros(n_tris + 1, dtype=np.uint32)  # RGBA packed per triangle
        self._lut = self._lut32.view(np.uint8).reshape(-1, 4)[:, :3]  # its RGB view
        self._lut[-1] = MISS_COLOR
        # body-frame facet normals and centroids of the target, world ones of the background
        self._tn_body, self._tc_body = self._facets(target.vertices, target.triangles)
        if background is not None:
            bn, bc = self._facets(background.vertices, background.triangles)
            self._lut[self.n_tt : n_tris] = self._shade(bn, bc, slice(self.n_tt, n_tris))

    def _init_background(self, background: SceneMesh | None) -> None:
        """The background is static: cast it once; frames cast only the target's window."""
        n_tris = self.n_tris
        self._target_tris = o3d.core.Tensor(self.target.triangles.astype(np.uint32))
        self._bg_z = np.full((self.h, self.w), np.inf, dtype=np.float32)
        self._bg_idx = np.full((self.h, self.w), n_tris, dtype=np.uint32)
        self._bg_n = np.zeros((self.h, self.w, 3), dtype=np.float32)
        if background is not None:
            bg = o3d.t.geometry.RaycastingScene()
            bg.add_triangles(
                o3d.core.Tensor(background.vertices.astype(np.float32)),
                o3d.core.Tensor(background.triangles.astype(np.uint32)),
            )
            hit = bg.cast_rays(self.rays)
            self._bg_z = hit["t_hit"].numpy().copy()
            prim = hit["primitive_ids"].numpy()
            self._bg_idx = np.where(self._bg_z < np.inf, prim + self.n_tt, n_tris).astype(np.uint32)
            self._bg_n = hit["primitive_normals"].numpy().copy()

    @staticmethod
    def _facets(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        n = np.cross(b - a, c - a)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return n, (a + b + c) / 3.0

    def _shade(
        self, n: np.ndarray, c: np.ndarray, rows: slice, lit: np.ndarray | None = None
    ) -> np.ndarray:
        """Per-facet RGB (uint8) for facet normals `n` and centroids `c` in the camera frame;
        `lit` False where a facet lies in a cast shadow."""
        L = self.light
        view = -c / np.linalg.norm(c, axis=1, keepdims=True)
        n = np.where((np.sum(n * view, axis=1) < 0)[:, None], -n, n)  # face the camera
        ldir = self._ldir
        ndl = np.clip(n @ ldir, 0.0, None)
        if lit is not None:
            ndl = ndl * lit
        h = view + ldir
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        ndh = np.clip(np.sum(n * h, axis=1), 0.0, None)
        spec = self._spec[rows] * ndh ** self._shin[rows] * (ndl > 0)
        light = L.intensity * np.asarray(L.color)
        rgb = self._albedo[rows] * (np.asarray(L.ambient) + ndl[:, None] * light)
        rgb = rgb + spec[:, None] * light
        return np.clip(255.0 * L.exposure * rgb, 0, 255).astype(np.uint8)

    def scene(self, T_cam_target: np.ndarray) -> o3d.t.geometry.RaycastingScene:
        """The whole scene (target at `T_cam_target` plus background) as one ray-casting scene:
        what a plain renderer would cast every frame (kept for comparison and tests)."""
        R, t = T_cam_target[:3, :3], T_cam_target[:3, 3]
        self._verts[: self.n_tv] = self.target.vertices @ R.T + t
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(self._verts), self._tris)
        return scene

    def _window(self, v: np.ndarray) -> tuple[int, int, int, int]:
        """Pixel rows v0:v1 and columns u0:u1 that can see the target (vertices `v`, camera
        frame): the bounding box of the projected vertices plus a pixel, clipped."""
        if v[:, 2].min() < 1e-3:  # (partly) behind the camera: cast everything
            return 0, self.h, 0, self.w
        fx, fy, cx, cy = self.K
        u, vv = fx * v[:, 0] / v[:, 2] + cx, fy * v[:, 1] / v[:, 2] + cy
        u0, u1 = (
            int(np.clip(np.floor(u.min()) - 1, 0, self.w)),
            int(np.clip(np.ceil(u.max()) + 2, 0, self.w)),
        )
        v0, v1 = (
            int(np.clip(np.floor(vv.min()) - 1, 0, self.h)),
            int(np.clip(np.ceil(vv.max()) + 2, 0, self.h)),
        )
        return v0, v1, u0, u1

    def render(self, T_cam_target: np.ndarray, index: int = 0, labels: bool = False) -> Rendered:
        """Render frame `index` (which fixes its noise) with the target at `T_cam_target`.

        One `cast_rays` call on a scene of the moved target alone, for the rays of its
        projected bounding box; merged with the cached cast of the static background by
        nearest hit. Identical to casting the whole scene through every pixel."""
        R, t = T_cam_target[:3, :3], T_cam_target[:3, 3]
        verts = (self.target.vertices @ R.T + t).astype(np.float32)
        z = self._bg_z.copy()
        idx = self._bg_idx.copy()
        normals = self._bg_n.copy()
        # the target's facets in the camera frame, normals turned towards the camera
        n, c = self._tn_body @ R.T, self._tc_body @ R.T + t
        n = np.where((np.sum(n * c, axis=1) > 0)[:, None], -n, n)
        lit = self._cast_target(verts, n, c, z, idx, normals)

        # colour: per-facet shading of the moved target, then one gather of packed RGBA
        self._lut[: self.n_tt] = self._shade(n, c, slice(0, self.n_tt), lit)
        rgba = self._lut32[idx].view(np.uint8).reshape(self.h, self.w, 4)

        n_px = self.w * self.h
        off = np.random.default_rng((self.seed, index)).integers(0, n_px, size=3)
        color = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        ir = self._ir_image(z, normals, idx, index) if self.ir else None  # z before the noise
        depth = self._depth(z, normals, idx, off)
        return Rendered(depth, color, self._label[idx] if labels else None, ir)

    def _cast_target(
        self,
        verts: np.ndarray,
        n: np.ndarray,
        c: np.ndarray,
        z: np.ndarray,
        idx: np.ndarray,
        normals: np.ndarray,
    ) -> np.ndarray | None:
        """Cast the moved target's window into z/idx/normals (nearest hit wins); with shadows,
        also one ray per sunlit facet towards the light. Returns which facets are lit."""
        lit = None
        v0, v1, u0, u1 = self._window(verts)
        if v1 > v0 and u1 > u0:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(verts), self._target_tris)
            win = self._rays_np[v0:v1, u0:u1].reshape(-1, 6)
            rays = [win]
            if self.shadows:  # one ray per sunlit facet towards the light, in the same call
                facing = np.nonzero(n @ self._ldir > 0)[0]
                o = c[facing] + 1.5e-3 * n[facing]
                d = np.broadcast_to(self._ldir, o.shape)
                rays.append(np.concatenate([o, d], axis=1).astype(np.float32))
            hit = scene.cast_rays(o3d.core.Tensor(np.concatenate(rays)))
            k, shape = len(win), (v1 - v0, u1 - u0)
            th = hit["t_hit"].numpy()
            _merge(
                z[v0:v1, u0:u1],
                idx[v0:v1, u0:u1],
                normals[v0:v1, u0:u1],
                th[:k].reshape(shape),
                hit["primitive_ids"].numpy()[:k].reshape(shape),
                hit["primitive_normals"].numpy()[:k].reshape(*shape, 3),
            )
            if self.shadows:
                lit = np.ones(self.n_tt, dtype=bool)
                lit[facing] = ~np.isfinite(th[k:])

        return lit

    def _depth(
        self, z: np.ndarray, normals: np.ndarray, idx: np.ndarray, off: np.ndarray
    ) -> np.ndarray:
        """The sensor's depth image from the ray hits, with its noise model."""
        n_px = self.w * self.h
        depth = np.empty((self.h, self.w), dtype=np.uint16)
        _depth_kernel(
            z,
            normals,
            idx,
            self._ir,
            self._dir,
            self._gauss[off[0] : off[0] + n_px].reshape(self.h, self.w),
            self._unif[off[1] : off[1] + n_px].reshape(self.h, self.w),
            self._unif[off[2] : off[2] + n_px].reshape(self.h, self.w),
            self.noise,
            self.cos_grazing,
            self.edge_m,
            self.mixed_fraction,
            self.min_range,
            self.max_range,
            self.depth_scale,
            depth,
        )
        return depth

    def _ir_image(self, z, normals, idx, index: int) -> np.ndarray:
        """The time-of-flight camera's IR amplitude: lit by its own emitter, so no preset's sun
        or lamp plays a part - reflectivity x cos(incidence) / z^2, the return strength the
        depth noise model uses, with shot noise (std sqrt of the signal) when `noise` is on."""
        hit = z < F32(1e30)
        cos = np.abs(np.sum(normals * self._dir, axis=2))
        zc = np.maximum(np.where(hit, z, 1.0), 0.1)
        amp = np.where(hit, self._ir[idx] * cos / (zc * zc), 0.0) * IR_FULL_SCALE
        if self.noise:
            rng = np.random.default_rng((self.seed, index, 1))
            amp = amp + np.sqrt(amp) * rng.standard_normal(amp.shape)
        return np.clip(np.rint(amp), 0, 65535).astype(np.uint16)


F32 = np.float32
IR_FULL_SCALE = 20000.0  # amplitude of a reflectivity-1 surface facing the sensor 1 m away
# The kernels release the GIL (`nogil`): the scenario renders in the graph's process, and a
# kernel holding the GIL stalls the tracker's thread. `bench.realtime`-style realtime runs of
# graphs/default.yaml, 20 deg at 30 Hz, interleaved, two rounds at load 9-20 on the 2 cores:
# tracker dropped 9.3 / 13.7 % of frames against 24.3 / 25.3 %, pose latency p99 163 / 199 ms
# against 356 / 434, its time blocked (GIL) 7.6 / 7.0 ms a frame against 9.6 / 14.3.


@numba.njit(cache=True, nogil=True)
def _merge(z, idx, normals, tz, tprim, tn):  # pragma: no cover - compiled
    """Where the target's hit is nearer than the background's, take the target's."""
    h, w = tz.shape
    for i in range(h):
        for j in range(w):
            if tz[i, j] < z[i, j]:
                z[i, j] = tz[i, j]
                idx[i, j] = tprim[i, j]
                normals[i, j, 0] = tn[i, j, 0]
                normals[i, j, 1] = tn[i, j, 1]
                normals[i, j, 2] = tn[i, j, 2]


@numba.njit(cache=True, nogil=True, fastmath=FAST)
def _depth_kernel(
    z,
    normals,
    idx,
    ir,
    d,
    gauss,
    unif,
    unif2,
    noise,
    cos_grazing,
    edge_m,
    mixed,
    zmin,
    zmax,
    scale,
    out,
):  # pragma: no cover - compiled
    """Kinect v2 depth effects in float32 passes over the pixels (in place on `z`), quantised
    into `out`. Misses are inf on input.

    Noise: sigma_z = (1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 tan^2 theta) mm times a weak-return
    factor sqrt(0.1 / r), 1..4, with r = ir cos(theta) / z^2; lost when theta > the grazing
    limit or, at random, when r < 0.008. Then mixed pixels at depth edges, then the range."""
    h, w = z.shape
    cg, em, mx = F32(cos_grazing), F32(edge_m), F32(mixed)
    lo, hi, sc = F32(zmin), F32(zmax), F32(scale)
    lost = np.zeros((h, w), dtype=np.bool_)
    if noise:
        for i in range(h):
            for j in range(w):
                zz = z[i, j]
                ok = zz < F32(1e30)
                zz = zz if ok else F32(0.0)
                c = abs(
                    normals[i, j, 0] * d[i, j, 0]
                    + normals[i, j, 1] * d[i, j, 1]
                    + normals[i, j, 2] * d[i, j, 2]
                )
                c = max(c, F32(1e-3))
                zc = max(zz, F32(0.1))
                r = ir[idx[i, j]] * c / (zc * zc)
                tan2 = min(F32(1.0) / (c * c) - F32(1.0), F32(30.0))
                sigma = (
                    F32(1.5)
                    - F32(0.5) * zc
                    + F32(0.3) * zc * zc
                    + F32(0.1) * zc * np.sqrt(zc) * tan2
                )
                weak = min(max(np.sqrt(F32(0.1) / r), F32(1.0)), F32(4.0))
                z[i, j] = zz + F32(1e-3) * sigma * weak * gauss[i, j] if ok else F32(0.0)
                lost[i, j] = c < cg or unif[i, j] < F32(1.0) - r * F32(125.0)
        # mixed pixels: at a depth edge the far pixel sometimes takes an in-between depth
        for i in range(h - 1):
            for j in range(w - 1):
                a = z[i, j]
                if unif2[i, j] >= mx or a <= F32(0.0):
                    continue
                b = z[i + 1, j]
                if b > F32(0.0) and abs(a - b) > em:
                    t = unif2[i + 1, j]
                    if b > a:
                        z[i + 1, j] = a + t * (b - a)
                    else:
                        z[i, j] = b + t * (a - b)
                a = z[i, j]
                b = z[i, j + 1]
                if b > F32(0.0) and abs(a - b) > em:
                    t = unif2[i, j + 1]
                    if b > a:
                        z[i, j + 1] = a + t * (b - a)
                    else:
                        z[i, j] = b + t * (a - b)
    for i in range(h):
        for j in range(w):
            zz = z[i, j]
            if lost[i, j] or not (lo <= zz <= hi):
                out[i, j] = 0
            else:
                out[i, j] = np.uint16(zz * sc + F32(0.5))
