"""vger_jax: VGER in JAX — from one RGB image to a collision-avoiding motion policy.

The public API is re-exported here explicitly; ``__all__`` lists it. The stages live in their
own sub-packages (``cloud``, ``udf``, ``policy``, ``arm``, ``uncertainty``, ``metrics``,
``sweep``), pure functions that return values; ``commands`` (the ``vger`` subcommands),
``pipeline`` and ``viz`` are the only code that writes run folders and draws; ``host`` and
``scenes`` are the model side; ``layout`` names every file of a run folder and ``storage``
writes them (see ARCHITECTURE.md, "Layers").
"""

from vger_jax._env import configure_gpu_gemm_flag as _configure_gpu_gemm_flag
from vger_jax._env import configure_xla_flags as _configure_xla_flags

_configure_xla_flags()  # before anything imports jax
_configure_gpu_gemm_flag()  # cuBLAS GEMMs on an NVIDIA GPU (measured: vger_jax._env)

from vger_jax import _deprecated  # noqa: E402

_deprecated.install()  # old module paths (vger_jax.udf.command, ...) keep working, with a warning

from vger_jax.arm.settings import ArmSettings  # noqa: E402  (no mujoco: the arm model loads on first use)
from vger_jax.cloud import (  # noqa: E402
    CloudError,
    PointCloud,
    Similarity,
    default_cloud_path,
    drop_nonfinite,
    filter_confidence,
    load_cloud,
    normalize_cloud,
    prepare_cloud,
    save_cloud,
    subsample_cloud,
)
from vger_jax.exports import (  # noqa: E402
    export_udf_mesh,
    export_video_transforms,
    export_viser_scene,
    nerfstudio_transforms,
    read_manifest,
    settings_from_manifest,
    udf_mesh,
)
from vger_jax.host import (  # noqa: E402
    Cameras,
    DepthFusion,
    HallucinatingFusion,
    Reconstruction,
    Reconstructor,
    RenderedVideo,
    SingleViewDepth,
    Video,
    VideoGenerator,
    camera_path,
    filter_by_confidence,
    subsample_frames,
)
from vger_jax.metrics.reconstruction import chamfer_distance, icp_align, reconstruction_error  # noqa: E402
from vger_jax.metrics.trajectory import (  # noqa: E402
    clearance,
    closest_approach,
    collision,
    discrete_frechet,
    mean_squared_jerk,
    normalized_frechet,
    success,
)
from vger_jax.parallel import batch_map, make_mesh, pad_batch, replicate, shard_batch, to_host  # noqa: E402
from vger_jax.pipeline import PipelineError, RunSettings, load_image, run_pipeline  # noqa: E402
from vger_jax.policy import (  # noqa: E402
    GeodesicGuidance,
    GoalUnreachableError,
    GuidanceConfig,
    MetricPolicy,
    PolicyConfig,
    Rollout,
    RolloutLossConfig,
    RolloutOutcome,
    box,
    capsule,
    check_problem,
    compute_rollouts,
    cylinder,
    fit_base_ds,
    framed_field,
    geodesic_guidance,
    goal_attractor,
    guidance_grid,
    learned_base_ds,
    make_guided_policy,
    make_policy,
    make_step_function,
    metric_tensor,
    plane,
    point_cloud_distance,
    policy_grid,
    rollout,
    rollout_loss,
    sample_starts,
    sphere,
    union,
)
from vger_jax.policy.settings import RolloutSettings  # noqa: E402
from vger_jax.progress import ProgressBar  # noqa: E402
from vger_jax.scenes import SCENE_NAMES, Scene, get_scene, render_views  # noqa: E402
from vger_jax.scenes.sensor import SensorModel, SensorScan, sensor_cloud, sensor_scan  # noqa: E402
from vger_jax.storage import RunFolderBusy, run_folder_lock  # noqa: E402
from vger_jax.sweep import SweepResult, policy_sweep, scene_problem, udf_problem, udf_sweep  # noqa: E402
from vger_jax.tracking import HistoryWriter, read_history, tensorboard_writer  # noqa: E402
from vger_jax.udf import (  # noqa: E402
    UDF,
    FitResult,
    RunMismatchError,
    SafetyReport,
    SafetyThresholds,
    UDFConfig,
    UDFFormatError,
    field_safety,
    fit_udf,
    load_training_points,
    safety_markers,
    safety_summary,
    udf_accuracy,
    udf_safety,
)
from vger_jax.uncertainty import (  # noqa: E402
    UncertaintyConfig,
    inflate,
    point_uncertainty,
    uncertainty_aware_field,
    uncertainty_field,
)

__version__ = "0.1.0"

# The arm stage imports mujoco (about 1.5 s); its names resolve on first use.
_ARM_NAMES = (
    "Arm",
    "ArmConfig",
    "ArmModelError",
    "ArmRollout",
    "JointLimitError",
    "MODELS",
    "arm_rollout",
    "forward_kinematics",
    "load_arm",
    "make_controller",
    "ArmOutcome",
    "compute_arm_rollouts",
)
_deprecated_names = _deprecated.forward(__name__, {"vger_jax.commands.arm": ("arm_command",)})


def __getattr__(name: str):
    if name in _ARM_NAMES:
        import vger_jax.arm as arm

        return getattr(arm, name)
    return _deprecated_names(name)  # vger_jax.arm_command: moved to vger_jax.commands.arm, with a warning


__all__ = [
    "__version__",
    # cloud
    "CloudError",
    "PointCloud",
    "Similarity",
    "default_cloud_path",
    "drop_nonfinite",
    "filter_confidence",
    "load_cloud",
    "normalize_cloud",
    "prepare_cloud",
    "save_cloud",
    "subsample_cloud",
    # udf
    "UDF",
    "FitResult",
    "RunMismatchError",
    "UDFConfig",
    "UDFFormatError",
    "fit_udf",
    "load_training_points",
    "udf_accuracy",
    "SafetyReport",
    "SafetyThresholds",
    "field_safety",
    "safety_markers",
    "safety_summary",
    "udf_safety",
    # policy
    "MetricPolicy",
    "PolicyConfig",
    "Rollout",
    "box",
    "capsule",
    "check_problem",
    "cylinder",
    "fit_base_ds",
    "goal_attractor",
    "learned_base_ds",
    "make_policy",
    "make_step_function",
    "metric_tensor",
    "plane",
    "point_cloud_distance",
    "rollout",
    "rollout_loss",
    "RolloutLossConfig",
    "sphere",
    "union",
    "RolloutOutcome",
    "compute_rollouts",
    "policy_grid",
    "sample_starts",
    # one process per run folder
    "RunFolderBusy",
    "run_folder_lock",
    "GeodesicGuidance",
    "GoalUnreachableError",
    "GuidanceConfig",
    "framed_field",
    "geodesic_guidance",
    "guidance_grid",
    "make_guided_policy",
    # host interface and offline (synthetic) backends
    "Cameras",
    "DepthFusion",
    "Reconstruction",
    "Reconstructor",
    "RenderedVideo",
    "SingleViewDepth",
    "Video",
    "VideoGenerator",
    "camera_path",
    "filter_by_confidence",
    "subsample_frames",
    # scenes (synthetic, exact geometry)
    "SCENE_NAMES",
    "Scene",
    "get_scene",
    "render_views",
    "SensorModel",
    "SensorScan",
    "sensor_cloud",
    "sensor_scan",
    # arm (resolved lazily)
    *_ARM_NAMES,
    # scale-out over devices (jax.sharding)
    "batch_map",
    "make_mesh",
    "pad_batch",
    "replicate",
    "shard_batch",
    "to_host",
    # the pipeline: one image to a policy, cached stages
    "PipelineError",
    "RunSettings",
    "RolloutSettings",
    "ArmSettings",
    "load_image",
    "run_pipeline",
    # sweeps: jit(vmap(...)) over configurations
    "SweepResult",
    "policy_sweep",
    "scene_problem",
    "udf_problem",
    "udf_sweep",
    # beyond the paper: uncertainty-aware fields (synthetic hallucination model to measure them)
    "HallucinatingFusion",
    "UncertaintyConfig",
    "inflate",
    "point_uncertainty",
    "uncertainty_aware_field",
    "uncertainty_field",
    # progress from inside compiled loops (vger_jax.progress.scan / report) and run histories
    "ProgressBar",
    "HistoryWriter",
    "read_history",
    "tensorboard_writer",
    # exports other tools open: meshes, nerfstudio cameras, viser scene files, manifests
    "export_udf_mesh",
    "export_video_transforms",
    "export_viser_scene",
    "nerfstudio_transforms",
    "read_manifest",
    "settings_from_manifest",
    "udf_mesh",
    # metrics
    "clearance",
    "closest_approach",
    "collision",
    "discrete_frechet",
    "mean_squared_jerk",
    "normalized_frechet",
    "success",
    "chamfer_distance",
    "icp_align",
    "reconstruction_error",
]
