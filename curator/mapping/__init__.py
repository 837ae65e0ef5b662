"""Point clouds, the 3D semantic distribution map (EMA fusion), its 2D projections and coverage."""

from curator.mapping.paint import decode_masks, dense_from_instances, encode_mask
from curator.mapping.pointcloud import intrinsics_tensor, pixel_rays, point_cloud, valid_depth
from curator.mapping.voxel_map import DEFAULT_LAMBDA, MAP_SIZE_M, VOXEL_M, MapGrid, SemanticVoxelMap, StepMeasures, map_memory_bytes

__all__ = [
    "DEFAULT_LAMBDA",
    "MAP_SIZE_M",
    "MapGrid",
    "SemanticVoxelMap",
    "StepMeasures",
    "VOXEL_M",
    "decode_masks",
    "dense_from_instances",
    "encode_mask",
    "intrinsics_tensor",
    "map_memory_bytes",
    "pixel_rays",
    "point_cloud",
    "valid_depth",
]
