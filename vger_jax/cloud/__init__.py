"""The point-cloud stage: read a cloud, clean it, rescale it to [-1, 1], subsample it.

open3d is imported only when a PCD file is read or written.
"""

from vger_jax.cloud.carving import fit_view_projection, free_space_keep
from vger_jax.cloud.flying import DepthLevels, depth_level_step, flying_pixel_grid_mask, flying_pixel_mask
from vger_jax.cloud.io import default_cloud_path, load_cloud, save_cloud
from vger_jax.cloud.preprocess import (
    drop_nonfinite,
    farthest_point_indices,
    filter_confidence,
    normalize_cloud,
    prepare_cloud,
    subsample_cloud,
)
from vger_jax.cloud.seen import SeenSpace, seen_space
from vger_jax.cloud.types import CloudError, PointCloud, Similarity

__all__ = [
    "CloudError",
    "DepthLevels",
    "PointCloud",
    "SeenSpace",
    "Similarity",
    "default_cloud_path",
    "depth_level_step",
    "drop_nonfinite",
    "farthest_point_indices",
    "filter_confidence",
    "flying_pixel_grid_mask",
    "flying_pixel_mask",
    "fit_view_projection",
    "free_space_keep",
    "load_cloud",
    "normalize_cloud",
    "prepare_cloud",
    "save_cloud",
    "seen_space",
    "subsample_cloud",
]
