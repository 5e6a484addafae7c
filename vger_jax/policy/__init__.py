"""Task-space motion policy: distance fields, base dynamical systems, metric modulation, rollouts.

``make_policy(field, goal)`` builds the paper's metric-modulated policy around any distance
field pytree (the trained ``vger_jax.udf.UDF`` or the analytic fields here);
``rollout(policy, starts, steps=T, dt=dt)`` integrates it in one jitted ``lax.scan``;
``compute_rollouts(field, goal, starts)`` rolls out and evaluates a batch (``RolloutOutcome``).
"""

from vger_jax.policy.base import (
    GoalAttractor,
    LearnedBaseDS,
    apply_mlp,
    demonstration_pairs,
    fit_base_ds,
    goal_attractor,
    init_mlp,
    learned_base_ds,
    saturate_speed,
)
from vger_jax.policy.fields import (
    Box,
    Capsule,
    Cylinder,
    DistanceField,
    Plane,
    PointCloudDistance,
    Sphere,
    Union,
    box,
    capsule,
    cylinder,
    plane,
    point_cloud_distance,
    sphere,
    union,
)
from vger_jax.policy.metric import (
    MetricPolicy,
    PolicyConfig,
    blow_up,
    blow_up_logit,
    distance_and_gradient,
    make_policy,
    metric_tensor,
    modulate,
    modulation_weight,
    qp_objective,
    qp_velocity,
)
from vger_jax.policy.losses import TERMS as LOSS_TERMS
from vger_jax.policy.losses import RolloutLossConfig, combine_terms, rollout_loss, rollout_loss_terms
from vger_jax.policy.rollout import INTEGRATORS, Rollout, check_problem, integrate_step, make_step_function, rollout
from vger_jax.policy.evaluation import RolloutOutcome, compute_rollouts
from vger_jax.policy.starts import sample_starts, start_box

__all__ = [
    "LOSS_TERMS",
    "RolloutLossConfig",
    "combine_terms",
    "rollout_loss",
    "rollout_loss_terms",
    "Box",
    "Capsule",
    "Cylinder",
    "DistanceField",
    "GoalAttractor",
    "INTEGRATORS",
    "LearnedBaseDS",
    "MetricPolicy",
    "Plane",
    "PointCloudDistance",
    "PolicyConfig",
    "Rollout",
    "Sphere",
    "Union",
    "apply_mlp",
    "blow_up",
    "blow_up_logit",
    "box",
    "capsule",
    "check_problem",
    "cylinder",
    "demonstration_pairs",
    "distance_and_gradient",
    "fit_base_ds",
    "goal_attractor",
    "init_mlp",
    "integrate_step",
    "learned_base_ds",
    "make_policy",
    "make_step_function",
    "metric_tensor",
    "modulate",
    "modulation_weight",
    "plane",
    "point_cloud_distance",
    "qp_objective",
    "qp_velocity",
    "rollout",
    "saturate_speed",
    "sphere",
    "union",
    # a batch of rollouts evaluated as one value; where they start
    "RolloutOutcome",
    "compute_rollouts",
    "sample_starts",
    "start_box",
]
