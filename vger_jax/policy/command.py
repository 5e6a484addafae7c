"""``vger rollout``: a trained UDF folder and a goal in, trajectories + metrics + figures out.

Everything is computed and rendered in memory first; only then are the files written, each
atomically (``vger_jax.storage``). An error anywhere before that leaves ``out`` untouched.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json

from vger_jax import layout

TRAJECTORIES_FILE = layout.TRAJECTORIES_FILE
METRICS_FILE = layout.ROLLOUT_METRICS_FILE
ROLLOUT_FIGURE = layout.ROLLOUT_FIGURE_FILE
VECTOR_FIELD_FIGURE = layout.VECTOR_FIELD_FIGURE_FILE


def sample_starts(field: Any, n: int, lo, hi, *, goal, min_clearance: float, min_goal_distance: float, seed: int = 0) -> np.ndarray:
    """``n`` starts (n, 3) uniform in the box [lo, hi] (3,), at least ``min_clearance`` from
    the surfaces (by the field) and ``min_goal_distance`` from the goal. Raises ValueError
    when the box has too little free space to find them."""
    import jax
    import jax.numpy as jnp

    if n <= 0:
        raise ValueError(f"random_starts must be > 0, got {n}")
    rng = np.random.default_rng(seed)
    lo, hi, goal = np.asarray(lo, np.float64), np.asarray(hi, np.float64), np.asarray(goal, np.float64)
    # Signed where the field has it: an unsigned distance is large again deep inside a solid.
    evaluate = jax.jit(lambda f, x: f.signed(x) if hasattr(f, "signed") else f(x))
    found: list[np.ndarray] = []
    count, tries = 0, 0
    while count < n:
        tries += 1
        if tries > 50:
            raise ValueError(
                f"found only {count} of {n} starts with clearance >= {min_clearance} in the box {lo.tolist()}..{hi.tolist()}; "
                "lower min_clearance or give --start")
        candidates = rng.uniform(lo, hi, (max(4 * n, 256), 3))
        distance = np.asarray(evaluate(field, jnp.asarray(candidates, jnp.float32)))
        ok = (distance >= min_clearance) & (np.linalg.norm(candidates - goal, axis=-1) >= min_goal_distance)
        found.append(candidates[ok])
        count += int(ok.sum())
    return np.concatenate(found)[:n]


def start_box(points, goal) -> tuple[np.ndarray, np.ndarray]:
    """The box random starts are drawn in: the points' and the goal's bounding box, 10% larger
    on each side; [-1, 1]^3 without points."""
    goal = np.asarray(goal, np.float64)
    if points is None or not len(points):
        return -np.ones(3), np.ones(3)
    lo, hi = np.minimum(points.min(0), goal), np.maximum(points.max(0), goal)
    pad = 0.1 * float(np.max(hi - lo))
    return lo - pad, hi + pad


def _load_udf(udf_dir: Path):
    """(field, training points or None); imports the UDF stage only when the command runs."""
    from vger_jax.udf.model import load_udf_and_points

    return load_udf_and_points(udf_dir)


def rollout_command(
    udf_dir,
    goal,
    *,
    out,
    start=None,
    random_starts: int | None = None,
    steps: int = 1000,
    dt: float = 0.01,
    seed: int = 0,
    integrator: str = "rk4",
    goal_tolerance: float = 0.02,
    min_start_clearance: float = 0.05,
    config=None,
    robot_radius: float = 0.02,
    uncertainty_radius: float = 0.0,
    uncertainty_dir=None,
) -> dict:
    """Rolls the metric-modulated policy of the UDF in ``udf_dir`` out towards ``goal`` (3,).

    Starts: ``start`` ((3,) or (B, 3)) or ``random_starts`` N, sampled uniformly in the
    bounding box of the training points and the goal, 10% larger (or [-1, 1]^3 without
    points), at least
    ``min_start_clearance`` from the surface. All lengths in the UDF's units, dt in time
    units. Writes into ``out``: trajectories.npz (trajectories (B, T+1, 3), starts, goal,
    reached_step, path_length, min_distance, dt), rollout_metrics.json, rollout.png
    (trajectories over the cloud + a field slice through the goal) and vector_field.png
    (base vs modulated flow on that slice). A trajectory counts as colliding when its
    minimum field value falls below ``robot_radius``.

    ``uncertainty_radius`` r > 0 (normalised units; beyond the paper) runs the policy on
    f − r·u(x) instead of f, with u(x) from the per-point uncertainty in ``uncertainty_dir``
    (``point_uncertainty.npz``; default ``udf_dir``); r = 0 is the paper's policy, unchanged.
    Returns the metrics dictionary.
    """
    import jax
    import jax.numpy as jnp

    from vger_jax.metrics.trajectory import mean_squared_jerk
    from vger_jax.policy.metric import PolicyConfig, make_policy
    from vger_jax.policy.rollout import check_problem, rollout
    from vger_jax.viz.policy_figures import figure_png, rollout_figure, vector_field_figure

    udf_dir, out = Path(udf_dir), Path(out)
    if (start is None) == (random_starts is None):
        raise ValueError("give exactly one of start or random_starts")
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {goal.tolist()}")
    config = config or PolicyConfig()

    t0 = time.perf_counter()
    field, points = _load_udf(udf_dir)
    if uncertainty_radius:
        from vger_jax.uncertainty import UncertaintyConfig, load_point_uncertainty, uncertainty_aware_field

        u_points, u, _ = load_point_uncertainty(uncertainty_dir or udf_dir)
        field = uncertainty_aware_field(field, u_points, u, UncertaintyConfig(radius=float(uncertainty_radius)),
                                        scale=float(field.scale))
    lo, hi = start_box(points, goal)
    if start is not None:
        starts = np.atleast_2d(np.asarray(start, np.float64))
    else:
        starts = sample_starts(field, int(random_starts), lo, hi, goal=goal, min_clearance=min_start_clearance,
                               min_goal_distance=4 * goal_tolerance, seed=seed)
    policy = make_policy(field, jnp.asarray(goal, jnp.float32), config=config)
    warnings = check_problem(policy, starts, goal_tolerance=goal_tolerance)
    load_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    result = jax.block_until_ready(rollout(policy, jnp.asarray(starts, jnp.float32), steps=steps, dt=dt,
                                           integrator=integrator, goal_tolerance=goal_tolerance))
    rollout_s = time.perf_counter() - t0
    traj = np.asarray(result.trajectories)
    if not np.all(np.isfinite(traj)):
        raise FloatingPointError("the rollout produced non-finite states; the UDF may be corrupt")
    reached = np.asarray(result.reached_step)
    path = np.asarray(result.path_length)
    min_dist = np.asarray(result.min_distance)
    straight = np.linalg.norm(starts - goal, axis=-1)
    jerk = np.asarray(mean_squared_jerk(result.trajectories, dt)) if steps >= 3 else np.full(len(starts), np.nan)
    collided = min_dist < robot_radius
    metrics = {
        "udf_dir": str(udf_dir),
        "goal": goal.tolist(),
        "num_starts": int(len(starts)),
        "start_source": "given" if start is not None else f"random ({random_starts}, seed {seed})",
        "steps": int(steps),
        "dt": float(dt),
        "integrator": integrator,
        "goal_tolerance": float(goal_tolerance),
        "robot_radius": float(robot_radius),
        "uncertainty_radius": float(uncertainty_radius),
        "policy_config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "warnings": warnings,
        "summary": {
            "reached_fraction": float(np.mean(reached >= 0)),
            "collision_fraction": float(np.mean(collided)),
            "success_fraction": float(np.mean((reached >= 0) & ~collided)),
            "min_distance": float(min_dist.min()),
            "mean_path_length": float(path.mean()),
            "mean_path_ratio": float(np.mean(path / np.maximum(straight, 1e-12))),
            "mean_time_to_goal": float(np.mean(reached[reached >= 0]) * dt) if np.any(reached >= 0) else None,
            "mean_squared_jerk": float(np.nanmean(jerk)),
        },
        "per_trajectory": {
            "start": starts.tolist(),
            "reached_step": reached.tolist(),
            "path_length": path.tolist(),
            "min_distance": min_dist.tolist(),
            "final_goal_error": np.asarray(result.final_goal_error).tolist(),
            "mean_squared_jerk": jerk.tolist(),
        },
        "timings_s": {"load_and_check": load_s, "rollout_incl_compile": rollout_s},
        "device": str(jax.devices()[0]),
        "host": platform.node(),
    }
    figure_lo, figure_hi = np.minimum(lo, traj.reshape(-1, 3).min(0)), np.maximum(hi, traj.reshape(-1, 3).max(0))
    pad = 0.1 * float(np.max(figure_hi - figure_lo))
    rollout_png = figure_png(rollout_figure(traj, field, goal=goal, points=points, title=f"Rollouts on {udf_dir.name}"))
    field_png = figure_png(vector_field_figure(policy, lo=figure_lo - pad, hi=figure_hi + pad))

    arrays = {
        "trajectories": traj,
        "starts": starts,
        "goal": goal,
        "reached_step": reached,
        "path_length": path,
        "min_distance": min_dist,
        "dt": np.asarray(dt),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(out / TRAJECTORIES_FILE, **arrays)
    atomic_write_bytes(out / ROLLOUT_FIGURE, rollout_png)
    atomic_write_bytes(out / VECTOR_FIELD_FIGURE, field_png)
    atomic_write_json(out / METRICS_FILE, metrics)  # last: its presence marks a complete run
    return metrics


def summarize_rollout(metrics: dict, out) -> str:
    """A few lines for the terminal."""
    s = metrics["summary"]
    lines = [
        f"rollouts: {out}  ({metrics['num_starts']} starts, {metrics['steps']} steps of {metrics['dt']:g}, {metrics['integrator']})",
        f"  reached {100 * s['reached_fraction']:.1f}%  collided {100 * s['collision_fraction']:.1f}%  "
        f"min distance {s['min_distance']:.4g}  mean path ratio {s['mean_path_ratio']:.3f}",
    ]
    lines += [f"  warning: {w}" for w in metrics["warnings"]]
    return "\n".join(lines)
