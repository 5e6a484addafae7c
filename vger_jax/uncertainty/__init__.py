"""Uncertainty-aware fields and policies (beyond the paper; its Sec. 5 names the problem).

Per-point uncertainty u_i in [0, 1] from the reconstructor's confidence and the distance of
each point's frame from the input view (``points``); a field u(x) by kernel regression of the
u_i (``field``); the policy's distance inflated where geometry is uncertain,
f_eff = f - r u(x) (``inflate``), which is the paper's policy for r = 0 or u = 0; and a
seeded hallucination model of the offline fusion to measure it against
(``vger_jax.host.hallucination``, SYNTHETIC; beside the other offline reconstructors).

    u_i = point_uncertainty(filter_by_confidence(recon))
    pts_n, u_n, similarity, _ = prepare_uncertain_cloud(recon.points, u_i, n_points=4000)
    policy = make_policy(inflate(field_n, uncertainty_field(pts_n, u_n, 0.1), radius=0.05), goal_n)
"""

from vger_jax._deprecated import forward
from vger_jax.uncertainty.field import (
    ConstantUncertainty,
    InflatedField,
    KernelUncertainty,
    constant_uncertainty,
    inflate,
    uncertainty_aware_field,
    uncertainty_field,
)
from vger_jax.uncertainty.points import (
    POINT_UNCERTAINTY_FILE,
    UncertaintyConfig,
    combine_uncertainty,
    confidence_uncertainty,
    frame_uncertainty,
    load_point_uncertainty,
    point_uncertainty,
    prepare_uncertain_cloud,
    save_point_uncertainty,
    training_point_uncertainty,
    view_angles,
)

__all__ = [
    "ConstantUncertainty",
    "InflatedField",
    "KernelUncertainty",
    "POINT_UNCERTAINTY_FILE",
    "UncertaintyConfig",
    "combine_uncertainty",
    "constant_uncertainty",
    "confidence_uncertainty",
    "frame_uncertainty",
    "inflate",
    "load_point_uncertainty",
    "point_uncertainty",
    "prepare_uncertain_cloud",
    "save_point_uncertainty",
    "training_point_uncertainty",
    "uncertainty_aware_field",
    "uncertainty_field",
    "view_angles",
]

# The hallucination model is a reconstructor and moved to the host side; its names still
# resolve here, with a DeprecationWarning.
__getattr__ = forward(
    __name__, {"vger_jax.host.hallucination": ("HALLUCINATION_MODES", "SEVERITIES", "HallucinatingFusion")}
)
