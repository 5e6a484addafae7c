"""The unsigned distance field stage: SIREN, multi-scale noise queries, exact NN targets,
the fit loop with checkpoints, the trained-field value (optionally blended with a distance grid),
its accuracy report and its safety report (false / missed obstacles)."""

from vger_jax.udf.accuracy import udf_accuracy
from vger_jax.udf.config import UDFConfig
from vger_jax.udf.grid import blend_for_config, blend_with_grid, corner_lower_bound, distance_grid
from vger_jax.udf.model import UDF, UDFFormatError, init_udf, load_training_points
from vger_jax.udf.outliers import sparse_point_mask
from vger_jax.udf.safety import (
    SafetyQueries,
    SafetyReport,
    SafetyThresholds,
    field_safety,
    safety_markers,
    safety_queries,
    safety_summary,
    udf_safety,
)
from vger_jax.udf.siren import Siren, init_siren
from vger_jax.udf.targets import KDTreeTargets, nearest_distance_brute
from vger_jax.udf.train import FitResult, RunMismatchError, fit_udf

__all__ = [
    "UDF",
    "UDFConfig",
    "UDFFormatError",
    "FitResult",
    "RunMismatchError",
    "Siren",
    "KDTreeTargets",
    "fit_udf",
    "init_siren",
    "init_udf",
    "load_training_points",
    "nearest_distance_brute",
    "udf_accuracy",
    "SafetyQueries",
    "SafetyReport",
    "SafetyThresholds",
    "blend_for_config",
    "blend_with_grid",
    "corner_lower_bound",
    "distance_grid",
    "field_safety",
    "safety_markers",
    "safety_queries",
    "safety_summary",
    "sparse_point_mask",
    "udf_safety",
]
