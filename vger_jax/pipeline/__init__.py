"""One image to a policy: every stage of VGER, each cached on disk in a run folder.

``run_pipeline(image, out, settings)`` runs

    input image -> video (VideoGenerator) -> K frames -> reconstruction (Reconstructor)
      -> confidence-filtered cloud -> UDF (SIREN fit) -> policy rollouts -> arm (optional) -> report

and writes each stage's output into its own folder of ``out`` (every name in
``vger_jax.layout``). The modules, in the order of the data:

- ``settings``: ``RunSettings`` (nesting ``UDFConfig``, ``PolicyConfig``, ``RolloutSettings``,
  ``ArmSettings``), its presets and ``PipelineError``; ``vger run``/``vger demo`` are generated from it.
- ``images``: the input image (any format to RGB uint8, crop and resize).
- ``backends``: video generators and reconstructors by name, their weights, the camera path.
- ``cache``: stage keys, records, ``previous/`` (see its docstring for the caching rules).
- ``stages``: one function per stage; values pass in memory from stage to stage.
- ``run``: the driver (``Pipeline``, ``run_pipeline``, ``summarize_run``), which holds the run
  folder's lock for the whole run and rewrites ``manifest.json`` after every stage.

The offline backends (``rendered``, ``depth-fusion``, ``single-view-depth``) render and fuse a
known synthetic scene; their outputs are labelled synthetic everywhere. The real ones (``seva``,
``dust3r``, ``vggt``, ``depth-anything``) live in ``vger_jax.host.adapters``.
"""

from vger_jax.pipeline.backends import (
    backend_settings,
    input_camera,
    make_reconstructor,
    make_video_generator,
    video_trajectory,
)
from vger_jax.pipeline.cache import (
    FORMAT_VERSION,
    RunDirectory,
    StageOutcome,
    stage_key,
)
from vger_jax.pipeline.images import (
    InputImage,
    load_image,
    png_bytes,
    read_png,
    resize_image,
)
from vger_jax.pipeline.run import STAGES, Pipeline, run_pipeline, summarize_run
from vger_jax.pipeline.settings import (
    FUSION_BACKENDS,
    MIN_IMAGE_SIDE,
    RUN_PRESETS,
    SINGLE_VIEW_BACKENDS,
    VIDEO_BACKENDS,
    PipelineError,
    RunSettings,
)
from vger_jax.pipeline.stages import auto_goal, load_reconstruction, load_video

__all__ = [
    "FORMAT_VERSION",
    "FUSION_BACKENDS",
    "InputImage",
    "MIN_IMAGE_SIDE",
    "Pipeline",
    "PipelineError",
    "RUN_PRESETS",
    "RunDirectory",
    "RunSettings",
    "SINGLE_VIEW_BACKENDS",
    "STAGES",
    "StageOutcome",
    "VIDEO_BACKENDS",
    "auto_goal",
    "backend_settings",
    "input_camera",
    "load_image",
    "load_reconstruction",
    "load_video",
    "make_reconstructor",
    "make_video_generator",
    "png_bytes",
    "read_png",
    "resize_image",
    "run_pipeline",
    "stage_key",
    "summarize_run",
    "video_trajectory",
]
