"""The TSDF volume's params, apart from the volume: a node's Params must load without Open3D
(`rvdslam check` and `rvdslam nodes` validate graphs without importing it)."""

from __future__ import annotations

from pydantic import Field

from rvdslam.runtime.node import Params


class VolumeParams(Params):
    """The volume's params, for every node that owns a TsdfVolume (mapper, model tracker)."""

    voxel_size: float = Field(
        0.005, gt=0, le=0.2, description="voxel edge length, the thesis's voxel_scale [m]"
    )
    depth_max: float = Field(
        5.0, gt=0, le=20.0, description="depth beyond which pixels are not fused [m]"
    )
    trunc_voxel_multiplier: float = Field(
        4.0, gt=0, le=32.0, description="truncation distance in voxels [voxels]"
    )
    block_resolution: int = Field(
        4, ge=2, le=32, description="voxels per block edge (4: 2 cm blocks at 5 mm) [voxels]"
    )
    block_count: int = Field(
        20000, ge=16, description="initial block capacity; grows by itself when full [blocks]"
    )
    weight_threshold: float = Field(
        3.0, ge=0, description="minimum fused weight of a voxel to appear in the mesh [frames]"
    )
    color: bool = Field(True, description="fuse colour too (off: depth only, less memory)")
    device: str = Field("CPU:0", description="Open3D device, e.g. CPU:0 or CUDA:0")
