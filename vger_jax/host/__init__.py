"""The host side: the interface between image/video models and JAX, cameras and camera paths,
and the offline (synthetic) backends, the seeded hallucination model among them."""

from vger_jax.host.cameras import (
    CAMERA_PRESETS,
    DEFAULT_FOV_DEG,
    camera_path,
    fov_from_intrinsics,
    intrinsics_from_fov,
    look_at_c2w,
    look_at_camera,
)
from vger_jax.host.hallucination import HALLUCINATION_MODES, SEVERITIES, HallucinatingFusion
from vger_jax.host.interface import (
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_SYNTHETIC,
    CONFIDENCE_KIND_VGGT,
    DEFAULT_CONFIDENCE_FILTERS,
    Cameras,
    Reconstruction,
    Reconstructor,
    Video,
    VideoGenerator,
    filter_by_confidence,
    subsample_frames,
    uniform_frame_indices,
)
from vger_jax.host.offline import DepthFusion, RenderedVideo, SingleViewDepth

__all__ = [
    "CAMERA_PRESETS",
    "CONFIDENCE_KIND_DUST3R",
    "CONFIDENCE_KIND_NONE",
    "CONFIDENCE_KIND_SYNTHETIC",
    "CONFIDENCE_KIND_VGGT",
    "Cameras",
    "DEFAULT_CONFIDENCE_FILTERS",
    "DEFAULT_FOV_DEG",
    "DepthFusion",
    "HALLUCINATION_MODES",
    "HallucinatingFusion",
    "Reconstruction",
    "Reconstructor",
    "SEVERITIES",
    "RenderedVideo",
    "SingleViewDepth",
    "Video",
    "VideoGenerator",
    "camera_path",
    "filter_by_confidence",
    "fov_from_intrinsics",
    "intrinsics_from_fov",
    "look_at_c2w",
    "look_at_camera",
    "subsample_frames",
    "uniform_frame_indices",
]
