"""Metrics of joint-space rollouts: end-effector path vs the task-space trajectory, link
clearance against the exact geometry, joint-limit violations, servo tracking error.

Host-side functions (NumPy in, plain numbers out), called on the arrays of an
``ArmRollout``; ``task_space_reference`` runs the policy alone (``vger_jax.policy.rollout``)
from the arm's end-effector start, so the two paths share start, policy and time step.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from numpy.typing import ArrayLike

LIMIT_TOLERANCE = 1e-6  # rad (rad/s): a joint counts as past a limit only beyond this rounding margin


@jax.jit
def clearance_values(field: Any, x: jax.Array) -> jax.Array:
    """The field's signed distance where it has one, else its unsigned distance, at x (..., 3)."""
    return field.signed(x) if hasattr(field, "signed") else field(x)


def task_space_reference(controller, ee_start, *, steps: int, dt: float) -> np.ndarray:
    """The policy's own trajectory (T+1, 3) (or (B, T+1, 3)) from ``ee_start`` (3,) or
    (B, 3), m: explicit Euler with the arm's dt, no goal freeze, as the arm integrates."""
    import jax.numpy as jnp

    from vger_jax.policy.rollout import rollout

    start = jnp.asarray(ee_start, jnp.asarray(controller.policy.goal).dtype)
    result = rollout(controller.policy, start, steps=steps, dt=dt, integrator="euler", goal_tolerance=0.0)
    return np.asarray(result.trajectories)


def path_deviation(ee_path: np.ndarray, reference: np.ndarray, start, goal) -> dict:
    """How far the arm's end-effector path (T+1, 3) strays from the task-space trajectory
    (T+1, 3), m: discrete Fréchet distance, the same normalised by |start - goal| (the
    paper's trajectory metric), and the largest distance at equal time steps."""
    import jax.numpy as jnp

    from vger_jax.metrics.trajectory import discrete_frechet

    ee_path, reference = np.asarray(ee_path, np.float64), np.asarray(reference, np.float64)
    frechet = float(discrete_frechet(jnp.asarray(ee_path, jnp.float32), jnp.asarray(reference, jnp.float32)))
    scale = max(float(np.linalg.norm(np.asarray(start, np.float64) - np.asarray(goal, np.float64))), 1e-12)
    return {
        "frechet": frechet,
        "normalized_frechet": frechet / scale,
        "max_same_time_distance": float(np.max(np.linalg.norm(ee_path - reference, axis=-1))),
    }


def sphere_clearance_series(
    sphere_paths: ArrayLike, radius: ArrayLike, field: Any = None, points: ArrayLike | None = None
) -> np.ndarray:
    """Clearance (..., S) m of every sphere at every recorded step: distance from the sphere
    centres (..., S, 3) to the exact geometry minus the radius (S,). Negative = penetration.

    field: an analytic field (its ``signed`` distance is used when it has one), or
    points: (N, 3) the exact point set (nearest distances by a KD-tree, unsigned).
    """
    paths = np.asarray(sphere_paths, np.float64)
    radius = np.asarray(radius, np.float64)
    if (field is None) == (points is None):
        raise ValueError("give exactly one of field or points")
    flat = paths.reshape(-1, 3)
    if points is not None:
        from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

        distance, _ = cKDTree(np.asarray(points, np.float64)).query(flat)
    else:
        import jax.numpy as jnp

        distance = np.asarray(clearance_values(field, jnp.asarray(flat, jnp.float32)), np.float64)
    return distance.reshape(paths.shape[:-1]) - radius


def limit_violations(
    joints: ArrayLike, lower, upper, joint_velocities: ArrayLike | None = None, velocity_limit=None
) -> dict:
    """Counts of (step, joint) entries past the position limits (joints (..., T+1, n) rad)
    and, when given, the velocity limits (joint_velocities (..., T, n) rad/s), with the
    largest excess of each, beyond ``LIMIT_TOLERANCE``."""
    joints = np.asarray(joints, np.float64)
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    excess = np.maximum(lower - joints, joints - upper)
    out = {
        "position_violations": int(np.sum(excess > LIMIT_TOLERANCE)),
        "max_position_excess": float(max(np.max(excess), 0.0)),
    }
    if joint_velocities is not None:
        speed_excess = np.abs(np.asarray(joint_velocities, np.float64)) - np.asarray(velocity_limit, np.float64)
        out["velocity_violations"] = int(np.sum(speed_excess > LIMIT_TOLERANCE))
        out["max_velocity_excess"] = float(max(np.max(speed_excess), 0.0))
    return out


def tracking_summary(tracking_error: np.ndarray | None, velocity_tracking_error: np.ndarray | None) -> dict | None:
    """RMS and max of the servo tracking errors (dynamics rollouts), per joint and overall."""
    if tracking_error is None:
        return None
    position = np.abs(np.asarray(tracking_error, np.float64))
    velocity = np.abs(np.asarray(velocity_tracking_error, np.float64))
    axes = tuple(range(position.ndim - 1))
    return {
        "position_rms_rad": float(np.sqrt(np.mean(position**2))),
        "position_max_rad": float(position.max()),
        "position_max_per_joint_rad": position.max(axis=axes).tolist(),
        "velocity_rms_rad_s": float(np.sqrt(np.mean(velocity**2))),
        "velocity_max_rad_s": float(velocity.max()),
    }


__all__ = [
    "LIMIT_TOLERANCE",
    "clearance_values",
    "limit_violations",
    "path_deviation",
    "sphere_clearance_series",
    "task_space_reference",
    "tracking_summary",
]
