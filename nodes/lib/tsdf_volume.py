"""A TSDF volume on Open3D's `t.geometry.VoxelBlockGrid`: integrate, raycast, mesh, reset.

The one TSDF implementation of rvdslam: the `tsdf` mapper node and the frame-to-model tracker
both use this class, so a fix to one is a fix to both. (The legacy `ScalableTSDFVolume`
integrated nothing in the Open3D 0.20 wheel when the mapper was written, hence the `t` API.)

Memory grows with the observed surface, not with the number of frames: voxels live in blocks
of `block_resolution`^3 allocated in a hash map on first sight of the surface; `block_count` is
only the initial capacity (the hash map grows by itself when more blocks are needed).

Per call the wrapper adds little to Open3D's own two calls (`compute_unique_block_coordinates`
and `integrate`): numpy images are wrapped zero-copy, intrinsic tensors are cached per camera,
and the extrinsic is one 4x4 inverse (`bench/mapper.py` measures the ratio).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
import open3d.core as o3c

from rvdslam.nodes.lib import se3
from rvdslam.nodes.lib.messages import Mesh
from rvdslam.nodes.lib.o3d_verbosity import errors_only
from rvdslam.nodes.lib.tsdf_params import VolumeParams

Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy [px]


@dataclass
class MeshArrays:
    """A mesh as numpy arrays: vertices Nx3 float32 [m], triangles Mx3 int32, colours in [0, 1]."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def message(self, seq: int, stamp: float) -> Mesh:
        """The `Mesh` message of this mesh."""
        return Mesh(
            seq=seq,
            stamp=stamp,
            vertices=self.vertices,
            triangles=self.triangles,
            colors=self.colors,
            normals=self.normals,
        )


@dataclass
class CloudArrays:
    """A point cloud as numpy arrays: points Nx3 float32 [m], colours in [0, 1], normals."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None


@dataclass
class Raycast:
    """A view of the model from one pose, as a frame-to-model tracker needs it.

    depth: HxW float32 [m], 0 where no surface was hit; color: HxWx3 float32 RGB in [0, 1];
    vertex: HxWx3 float32 points in the camera frame [m]; normal: HxWx3 float32 unit normals
    in the camera frame. Fields not asked for are None.
    """

    depth: np.ndarray
    color: np.ndarray | None = None
    vertex: np.ndarray | None = None
    normal: np.ndarray | None = None


def _image(array: np.ndarray, device: o3c.Device | None = None) -> o3d.t.geometry.Image:
    """Wrap a numpy image for Open3D without copying (copies only if not C-contiguous);
    moved to `device` when that is not the CPU (camera matrices stay on the CPU)."""
    image = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(array)))
    return image if device is None else image.to(device)


def _cropped(result: Any, attributes: list[str], width: int, height: int) -> Raycast:
    """Open3D's ray-cast `attributes` (rendered padded to a multiple of 8) cropped to
    `width` x `height`."""
    crop = (slice(0, height), slice(0, width))

    def image(name: str) -> np.ndarray | None:
        return np.ascontiguousarray(result[name].numpy()[crop]) if name in attributes else None

    color = image("color")
    return Raycast(
        depth=np.ascontiguousarray(result["depth"].numpy()[..., 0][crop]),
        color=np.clip(color, 0.0, 1.0) if color is not None else None,
        vertex=image("vertex"),
        normal=image("normal"),
    )


class TsdfVolume:
    """A truncated signed distance volume in voxel blocks, with optional colour.

    Attributes per voxel: tsdf (float32), weight and colour (uint16 with colour, which the
    Open3D kernel accepts and which halves the memory of float32; float32 weight without).
    Truncation is `trunc_voxel_multiplier` x `voxel_size` (4 x 5 mm suits 2 cm thin panels).
    """

    def __init__(
        self,
        voxel_size: float = 0.005,
        block_resolution: int = 4,
        block_count: int = 20000,
        trunc_voxel_multiplier: float = 4.0,
        depth_max: float = 5.0,
        weight_threshold: float = 3.0,
        color: bool = True,
        device: str = "CPU:0",
    ) -> None:
        self.voxel_size = float(voxel_size)
        self.block_resolution = int(block_resolution)
        self.block_count = int(block_count)
        self.trunc = float(trunc_voxel_multiplier)
        self.depth_max = float(depth_max)
        self.weight_threshold = float(weight_threshold)
        self.color = bool(color)
        self.device = o3c.Device(device)
        self._to = None if self.device.get_type() == o3c.Device.DeviceType.CPU else self.device
        self._intrinsics: dict[tuple[float, ...], o3c.Tensor] = {}
        # False: Open3D's kernels for everything (bench/model_tracker.py's "before")
        self.numba_kernels = True
        self.reset()

    @classmethod
    def from_params(cls, p: VolumeParams) -> TsdfVolume:
        """A volume configured by a node's params (any subclass of VolumeParams)."""
        return cls(**{name: getattr(p, name) for name in VolumeParams.model_fields})

    # --- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the map (a fresh, empty grid; the old one's memory is released)."""
        if self.color:
            names: tuple[str, ...] = ("tsdf", "weight", "color")
            dtypes: tuple[o3c.Dtype, ...] = (o3c.float32, o3c.uint16, o3c.uint16)
            channels: tuple[int, ...] = (1, 1, 3)
        else:
            names, dtypes, channels = ("tsdf", "weight"), (o3c.float32, o3c.float32), (1, 1)
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            names,
            dtypes,
            channels,
            self.voxel_size,
            self.block_resolution,
            self.block_count,
            self.device,
        )
        self._frustum: o3c.Tensor | None = None  # block coordinates of the last integration
        self.frames_integrated = 0
        self._released: tuple[int, int] | None = None

    def release(self) -> None:
        """Free the voxels of a volume that is done (its node's stream ended), keeping its
        figures (`active_blocks`, `memory_bytes`) readable; `reset` makes it usable again."""
        if self._released is None:
            self._released = (self.active_blocks, self.capacity_blocks)
        self.grid = self._frustum = None

    @property
    def active_blocks(self) -> int:
        """Number of allocated voxel blocks: the memory figure, grows with the surface."""
        if self._released is not None:
            return self._released[0]
        return int(self.grid.hashmap().size())

    @property
    def capacity_blocks(self) -> int:
        """Blocks the hash map has room for before it grows again."""
        if self._released is not None:
            return self._released[1]
        return int(self.grid.hashmap().capacity())

    @property
    def bytes_per_voxel(self) -> int:
        return 12 if self.color else 8

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the allocated blocks' voxels (the capacity's buffers may be larger)."""
        return self.active_blocks * self.block_resolution**3 * self.bytes_per_voxel

    def _K(self, fx: float, fy: float, cx: float, cy: float) -> o3c.Tensor:
        key = (fx, fy, cx, cy)
        K = self._intrinsics.get(key)
        if K is None:
            if len(self._intrinsics) >= 16:  # a camera whose intrinsics keep changing
                self._intrinsics.clear()
            K = o3c.Tensor(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
            self._intrinsics[key] = K
        return K

    # --- fusion ---------------------------------------------------------------------------
    def integrate(
        self,
        depth: np.ndarray,
        color: np.ndarray | None,
        intrinsics: Intrinsics,
        T_map_camera: np.ndarray,
        depth_scale: float = 1000.0,
    ) -> int:
        """Fuse one frame seen from `T_map_camera`; returns the number of blocks it touched.

        depth: HxW uint16 in `1/depth_scale` m (or float32 in the same units), 0 = invalid;
        color: HxWx3 uint8 RGB or None (ignored by a depth-only volume). A colour image of
        another size than the depth is assumed to cover the same field of view.
        """
        fx, fy, cx, cy = intrinsics
        K = self._K(fx, fy, cx, cy)
        T_camera_map = se3.inv(np.asarray(T_map_camera, dtype=np.float64))
        extrinsic = o3c.Tensor(T_camera_map)
        d = _image(depth, self._to)
        blocks = self.grid.compute_unique_block_coordinates(
            d, K, extrinsic, depth_scale, self.depth_max, self.trunc
        )
        color = color if self.color else None
        Kc = intrinsics
        if color is not None and color.shape[:2] != depth.shape[:2]:
            sx, sy = color.shape[1] / depth.shape[1], color.shape[0] / depth.shape[0]
            Kc = (fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
        if self.numba_kernels and self._to is None:  # see `tsdf_raycast.integrate`
            self._fuse(blocks, depth, color, intrinsics, Kc, T_camera_map, depth_scale)
        elif color is not None:
            self.grid.integrate(
                blocks,
                d,
                _image(color, self._to),
                K,
                self._K(*Kc),
                extrinsic,
                depth_scale,
                self.depth_max,
                self.trunc,
            )
        else:
            self.grid.integrate(blocks, d, K, extrinsic, depth_scale, self.depth_max, self.trunc)
        self._frustum = blocks
        self.frames_integrated += 1
        return int(blocks.shape[0])

    def _fuse(
        self,
        blocks: o3c.Tensor,
        depth: np.ndarray,
        color: np.ndarray | None,
        K: Intrinsics,
        Kc: Intrinsics,
        T_camera_map: np.ndarray,
        depth_scale: float,
    ) -> None:
        """Open3D's integration of `blocks` (allocated here as Open3D's `integrate` does), in
        place on the grid's buffers by `tsdf_raycast.integrate`."""
        from rvdslam.nodes.lib.tsdf_raycast import integrate  # numba: on use

        if blocks.shape[0] == 0:
            return
        hashmap = self.grid.hashmap()
        # Only the blocks not yet allocated are activated: Open3D grows (rehashes) the map
        # when its size plus the keys passed exceeds the capacity, new or not, so passing
        # them all grew it long before it was full. On redkitchen-50 (20,000 blocks, 7,616
        # passed at 12,393 allocated, 15,905 at the end) that growth took 0.81 s of CPU in
        # one frame, 16 ms a frame over the 50; the same keys allocate the same buffers.
        buf, found = hashmap.find(blocks)
        new = blocks[found.logical_not()]
        if new.shape[0]:
            hashmap.activate(new)
            buf, _ = hashmap.find(blocks)  # after activate: the buffers may have been reallocated
        r = self.block_resolution
        tsdf = self.grid.attribute("tsdf").numpy().reshape(-1, r, r, r)
        weight = self.grid.attribute("weight").numpy().reshape(-1, r, r, r)
        image: np.ndarray
        if color is None:
            voxels, image = np.zeros((0, r, r, r, 3), np.uint16), np.zeros((1, 1, 3), np.uint8)
        else:
            voxels = self.grid.attribute("color").numpy().reshape(-1, r, r, r, 3)
            image = np.float32(255.0) * color if color.dtype == np.float32 else color  # as Open3D
        integrate(
            tsdf,
            weight,
            voxels,
            blocks.numpy(),
            buf.numpy(),
            np.ascontiguousarray(depth),
            np.ascontiguousarray(image),
            np.asarray(K, dtype=np.float64),
            np.asarray(Kc, dtype=np.float64),
            T_camera_map,
            float(depth_scale),
            self.voxel_size,
            self.trunc * self.voxel_size,
            self.depth_max,
        )

    def raycast(
        self,
        T_map_camera: np.ndarray,
        intrinsics: Intrinsics,
        width: int,
        height: int,
        *,
        color: bool = False,
        vertex: bool = False,
        normal: bool = False,
        depth_min: float = 0.1,
        depth_max: float | None = None,
        all_blocks: bool = False,
    ) -> Raycast:
        """Render the model's surface from `T_map_camera` (the predicted pose of a new frame).

        By default only the blocks of the last integrated frame are searched (Open3D's dense
        SLAM does the same: right for small motion between frames, and much cheaper);
        `all_blocks` searches the whole map. An empty map renders an all-zero depth.

        Open3D's ray caster reads the voxel at floor(p / voxel_size), which puts the surface
        half a voxel off along +x +y +z of the map (measured on a box at 5 mm voxels: depth
        biased by -3.2 mm and +2.5 mm on two views); the camera is moved by that half voxel
        so the lookup becomes nearest-voxel (signed bias then 0.2-0.9 mm). Depth, vertex and
        normal are unchanged by the shift, as the rays move with the camera.

        Depth alone (what a tracker needs) is rendered on the CPU by `tsdf_raycast` (Open3D's
        march without its copy of the whole block map per call); colour, vertex or normal maps
        (or another device) by Open3D.
        """
        if self.active_blocks == 0:
            return Raycast(depth=np.zeros((height, width), np.float32))
        blocks = self._search_blocks(all_blocks)
        color = color and self.color
        T = np.array(T_map_camera, dtype=np.float64)
        T[:3, 3] += 0.5 * self.voxel_size
        depth_max = self.depth_max if depth_max is None else depth_max
        if self.numba_kernels and not (color or vertex or normal) and self._to is None:
            return Raycast(
                self._depth_view(blocks, T, intrinsics, width, height, depth_min, depth_max)
            )
        attributes = ["depth"]
        attributes += ["color"] * color + ["vertex"] * vertex + ["normal"] * normal
        extrinsic = o3c.Tensor(se3.inv(T))
        # Open3D reads its range map at (u/8, v/8) and may march forever past it when the image
        # size is not a multiple of 8 (Open3D issue 6821): render padded, crop after
        w8, h8 = -(-int(width) // 8) * 8, -(-int(height) // 8) * 8
        # Open3D's ray caster reports each growth of its range map as a warning, several per
        # frame when the model grows: noise for users, so only its errors are shown
        with errors_only():
            result = self.grid.ray_cast(
                blocks,
                self._K(*intrinsics),
                extrinsic,
                w8,
                h8,
                attributes,
                1.0,  # depth_scale: depth comes back in metres
                depth_min,
                depth_max,
                self.weight_threshold,
                self.trunc,
            )
        return _cropped(result, attributes, int(width), int(height))

    def _depth_view(
        self,
        blocks: o3c.Tensor,
        T_map_camera: np.ndarray,
        intrinsics: Intrinsics,
        width: int,
        height: int,
        depth_min: float,
        depth_max: float,
    ) -> np.ndarray:
        """Depth of the surface in `blocks` seen from `T_map_camera` (numba, in place on the
        grid's buffers: views of Open3D's tensors, no copy)."""
        from rvdslam.nodes.lib.tsdf_raycast import block_lookup, raycast_depth  # numba: on use

        if blocks.shape[0] == 0:
            return np.zeros((height, width), np.float32)
        buf, found = self.grid.hashmap().find(blocks)
        lookup, lo = block_lookup(blocks.numpy(), buf.numpy(), found.numpy())
        r = self.block_resolution
        tsdf = self.grid.attribute("tsdf").numpy().reshape(-1, r, r, r)
        weight = self.grid.attribute("weight").numpy().reshape(-1, r, r, r)
        return raycast_depth(
            tsdf,
            weight,
            lookup,
            lo,
            T_map_camera,
            np.asarray(intrinsics, dtype=np.float64),
            int(width),
            int(height),
            self.voxel_size,
            r,
            self.trunc * self.voxel_size,
            self.weight_threshold,
            float(depth_min),
            float(depth_max),
        )

    def _search_blocks(self, all_blocks: bool) -> o3c.Tensor:
        """The blocks a ray cast searches: the last integrated frame's, or every one."""
        if self._frustum is not None and not all_blocks:
            return self._frustum
        hashmap = self.grid.hashmap()
        return hashmap.key_tensor()[hashmap.active_buf_indices().to(o3c.int64)]

    # --- extraction -----------------------------------------------------------------------
    def extract_mesh(self, weight_threshold: float | None = None) -> MeshArrays:
        """The zero level set as a triangle mesh (marching cubes over the allocated blocks)."""
        if self.active_blocks == 0:
            return MeshArrays(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
        w = self.weight_threshold if weight_threshold is None else weight_threshold
        mesh = self.grid.extract_triangle_mesh(w)
        if "positions" not in mesh.vertex or mesh.vertex.positions.shape[0] == 0:
            return MeshArrays(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
        colors = (
            np.clip(mesh.vertex.colors.numpy(), 0.0, 1.0).astype(np.float32)
            if self.color and "colors" in mesh.vertex
            else None
        )
        return MeshArrays(
            vertices=mesh.vertex.positions.numpy().astype(np.float32, copy=False),
            triangles=mesh.triangle.indices.numpy().astype(np.int32),
            colors=colors,
            normals=mesh.vertex.normals.numpy() if "normals" in mesh.vertex else None,
        )

    def extract_point_cloud(self, weight_threshold: float | None = None) -> CloudArrays:
        """Points on the zero level set (one per surface crossing along the voxel edges)."""
        if self.active_blocks == 0:
            return CloudArrays(np.zeros((0, 3), np.float32))
        w = self.weight_threshold if weight_threshold is None else weight_threshold
        pcd = self.grid.extract_point_cloud(w)
        if "positions" not in pcd.point or pcd.point.positions.shape[0] == 0:
            return CloudArrays(np.zeros((0, 3), np.float32))
        colors = (
            np.clip(pcd.point.colors.numpy(), 0.0, 1.0).astype(np.float32)
            if self.color and "colors" in pcd.point
            else None
        )
        return CloudArrays(
            points=pcd.point.positions.numpy().astype(np.float32, copy=False),
            colors=colors,
            normals=pcd.point.normals.numpy() if "normals" in pcd.point else None,
        )
