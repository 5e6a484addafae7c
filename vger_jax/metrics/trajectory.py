"""Trajectory metrics: discrete Fréchet distance, clearance, collision, success, smoothness.

All are jnp functions of arrays, so they jit, vmap over pairs / batches and differentiate
(almost everywhere: Fréchet and clearance are min/max compositions).

Discrete Fréchet distance (Eiter & Mannila 1994): with d[i, j] = |P_i - Q_j|,
c[i, j] = max(d[i, j], min(c[i-1, j], c[i-1, j-1], c[i, j-1])), DFD = c[n-1, m-1].
Rows are scanned in order. Within a row, with a_j = min(c[i-1, j], c[i-1, j-1]), the
recurrence c_j = max(d_j, min(a_j, c_{j-1})) applies the clamp x -> clip(x, d_j, max(a_j, d_j))
to c_{j-1}; clamps compose into clamps (associatively), so a whole row is one
``lax.associative_scan`` of O(m log m) work instead of m sequential steps.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from vger_jax.numerics import safe_norm


def _compose_clamps(first, second):
    """Clamp pairs (lo, hi), lo <= hi: the map x -> second(first(x)) as one clamp."""
    lo1, hi1 = first
    lo2, hi2 = second
    return jnp.clip(lo1, lo2, hi2), jnp.clip(hi1, lo2, hi2)


def _frechet_row(previous: jax.Array, d_row: jax.Array) -> jax.Array:
    """Row i of the coupling table from row i-1: both (m,)."""
    shifted = jnp.concatenate([jnp.full((1,), jnp.inf, previous.dtype), previous[:-1]])
    a = jnp.minimum(previous, shifted)  # a_0 = c[i-1, 0]
    lo, hi = d_row, jnp.maximum(a, d_row)
    # The row starts from c_{-1} = +inf, so c_j = (prefix clamp)(+inf) = its upper bound.
    _, c = jax.lax.associative_scan(_compose_clamps, (lo, hi))
    return c


def discrete_frechet(
    p: jax.Array, q: jax.Array, p_length: jax.Array | int | None = None, q_length: jax.Array | int | None = None
) -> jax.Array:
    """Discrete Fréchet distance between polylines p (n, D) and q (m, D); scalar, same units.

    n and m may differ. For padded batches pass the true lengths ``p_length`` <= n and
    ``q_length`` <= m (ints or int arrays, >= 1): points past them are ignored, so
    ``jax.vmap(discrete_frechet)(P, Q, n, m)`` handles ragged pairs in one program.
    Distances are direct differences (no |p|^2 - 2 p.q + |q|^2 cancellation).
    """
    p = jnp.asarray(p)
    q = jnp.asarray(q)
    if p.ndim != 2 or q.ndim != 2 or p.shape[1] != q.shape[1] or p.shape[0] == 0 or q.shape[0] == 0:
        raise ValueError(f"p and q must be non-empty (n, D) and (m, D) arrays, got {p.shape} and {q.shape}")
    n, m = p.shape[0], q.shape[0]
    p_last = jnp.asarray(n if p_length is None else p_length, jnp.int32) - 1
    q_last = jnp.asarray(m if q_length is None else q_length, jnp.int32) - 1
    return _frechet(p, q, p_last, q_last)


@jax.jit
def _frechet(p: jax.Array, q: jax.Array, p_last: jax.Array, q_last: jax.Array) -> jax.Array:
    d = safe_norm(p[:, None, :] - q[None, :, :])  # (n, m)
    row0 = jax.lax.cummax(d[0])
    answer0 = row0[q_last]

    def body(carry, inputs):
        previous, answer = carry
        i, d_row = inputs
        row = _frechet_row(previous, d_row)
        return (row, jnp.where(i == p_last, row[q_last], answer)), None

    rows = (jnp.arange(1, p.shape[0], dtype=jnp.int32), d[1:])
    (_, answer), _ = jax.lax.scan(body, (row0, answer0), rows)
    return answer


def normalized_frechet(p: jax.Array, q: jax.Array, start: jax.Array, goal: jax.Array, **lengths) -> jax.Array:
    """DFD(p, q) / |start - goal| (the paper's motion metric), dimensionless.

    start, goal (D,). A zero-length task has no scale: the result is then inf (or nan when
    the DFD is also 0), so such a problem cannot pass silently as a perfect match.
    """
    return discrete_frechet(p, q, **lengths) / safe_norm(jnp.asarray(start) - jnp.asarray(goal))


def clearance(trajectory: jax.Array, field: Any, *, signed: bool | None = None) -> jax.Array:
    """Minimum distance to the obstacles along trajectories (..., T, 3) -> (...), world units.

    signed: use ``field.signed`` (negative inside a solid); default: when the field has it.
    An unsigned field cannot see penetration (deep inside a thick solid its value is large
    again), so a collision test should use a signed reference where one exists.
    """
    use_signed = hasattr(field, "signed") if signed is None else signed
    if use_signed and not hasattr(field, "signed"):
        raise ValueError(f"{type(field).__name__} has no signed distance")
    values = field.signed(trajectory) if use_signed else field(trajectory)
    return jnp.min(values, axis=-1)


def collision(trajectory: jax.Array, field: Any, robot_radius: float = 0.0, *, signed: bool | None = None) -> jax.Array:
    """(...) bool: the trajectory's clearance (signed when available) falls below robot_radius."""
    return clearance(trajectory, field, signed=signed) < robot_radius


def goal_reached(trajectory: jax.Array, goal: jax.Array, tolerance: float) -> jax.Array:
    """(...) bool: the final point of trajectories (..., T, 3) lies within tolerance of goal (3,)."""
    return safe_norm(trajectory[..., -1, :] - goal) <= tolerance


def success(
    trajectory: jax.Array, goal: jax.Array, field: Any, *, tolerance: float, robot_radius: float = 0.0
) -> jax.Array:
    """(...) bool: reached the goal and never collided."""
    return goal_reached(trajectory, goal, tolerance) & ~collision(trajectory, field, robot_radius)


def path_length(trajectory: jax.Array) -> jax.Array:
    """(..., T, 3) -> (...): sum of segment lengths, world units."""
    return jnp.sum(safe_norm(jnp.diff(trajectory, axis=-2)), axis=-1)


def mean_squared_jerk(trajectory: jax.Array, dt: float) -> jax.Array:
    """(..., T, 3) -> (...): mean over t of |x'''(t)|^2 by third finite differences,
    (world units / time^3)^2. Needs T >= 4; a trajectory holding still adds zeros."""
    if trajectory.shape[-2] < 4:
        raise ValueError(f"mean_squared_jerk needs at least 4 points, got {trajectory.shape[-2]}")
    jerk = jnp.diff(trajectory, n=3, axis=-2) / dt**3
    return jnp.mean(jnp.sum(jerk * jerk, -1), -1)


def closest_approach(trajectories, points, *, tree=None, chunk: int = 200_000):
    """Closest approach of trajectories (..., T, 3) to a point cloud (N, 3): (...) world units.

    Host-side and exact (scipy ``cKDTree`` in float64), for the full-resolution cloud a field
    was fitted to: the field's own minimum along a trajectory is not a collision check when
    the field over-reads distances near thin or sparsely sampled structure. Non-finite cloud
    points (organised depth with NaNs) are dropped. ``tree``: a prebuilt ``cKDTree`` of the
    finite points, to reuse across calls. Not differentiable (NumPy in, NumPy out).
    """
    import numpy as np
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

    traj = np.asarray(trajectories, np.float64)
    if traj.ndim < 2 or traj.shape[-1] != 3:
        raise ValueError(f"trajectories must have shape (..., T, 3), got {traj.shape}")
    if tree is None:
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            raise ValueError("the point cloud has no finite points")
        tree = cKDTree(pts)
    flat = traj.reshape(-1, 3)
    d = np.empty(len(flat))
    for i in range(0, len(flat), chunk):
        d[i : i + chunk] = tree.query(flat[i : i + chunk], workers=-1)[0]
    return d.reshape(traj.shape[:-1]).min(axis=-1)
