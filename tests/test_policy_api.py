"""The policy stage's public surface: every name in ``__all__`` imports, and the names the
rest of the project relies on are there."""

import vger_jax.metrics.trajectory as trajectory_metrics
import vger_jax.policy as policy

REQUIRED = {
    "MetricPolicy",
    "make_policy",
    "PolicyConfig",
    "rollout",
    "Rollout",
    "check_problem",
    "integrate_step",
    "make_step_function",
    "goal_attractor",
    "learned_base_ds",
    "fit_base_ds",
    "sphere",
    "box",
    "capsule",
    "cylinder",
    "plane",
    "union",
    "point_cloud_distance",
    "metric_tensor",
    "modulate",
    "qp_velocity",
}


def test_all_names_import():
    assert set(policy.__all__) >= REQUIRED
    for name in policy.__all__:
        assert getattr(policy, name) is not None, name
    assert len(set(policy.__all__)) == len(policy.__all__)


def test_trajectory_metrics_names():
    for name in (
        "discrete_frechet",
        "normalized_frechet",
        "clearance",
        "collision",
        "success",
        "goal_reached",
        "path_length",
        "mean_squared_jerk",
    ):
        assert callable(getattr(trajectory_metrics, name))
