"""A batch of policy rollouts evaluated: trajectories and their metrics, as one value.

``compute_rollouts(field, goal, starts)`` builds the metric policy around ``field``, checks the
problem, rolls every start out in one jitted call and returns a ``RolloutOutcome``: the
arrays ``vger rollout`` saves (``arrays()``) and the numbers it reports (``summary()``,
``per_trajectory()``). No files, no figures: ``vger_jax.commands.rollout`` writes and draws.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.metrics.trajectory import closest_approach, mean_squared_jerk
from vger_jax.policy.guidance import GuidanceConfig, GuidanceGrid, guidance_grid, make_guided_policy
from vger_jax.policy.metric import MetricPolicy, PolicyConfig, field_frame_scale, make_policy
from vger_jax.policy.rollout import check_problem, rollout

# A trajectory whose minimum field value falls below this (world units) counts as colliding.
DEFAULT_ROBOT_RADIUS = 0.02
# Distance to the goal (world units) at which a trajectory counts as arrived and holds still.
DEFAULT_GOAL_TOLERANCE = 0.02
# Random starts keep at least this distance (world units) from the surfaces.
DEFAULT_MIN_START_CLEARANCE = 0.05
# ... and at least this many goal tolerances from the goal.
START_GOAL_DISTANCE_TOLERANCES = 4
# The base DS of the policy: "geodesic" (``GeodesicGuidance``, around obstacles; the product's
# default, EXPERIMENTS.md section 6) or "none" (the paper's straight-line attractor).
GUIDANCE_CHOICES = ("geodesic", "none")
# Without a box, the guidance grid covers the starts and the goal grown by this share of
# their largest side on every side.
GUIDANCE_BOX_PAD = 0.5


@dataclasses.dataclass(frozen=True)
class RolloutOutcome:
    """What ``compute_rollouts`` returns. World units; B starts, T steps.

    trajectories (B, T+1, 3); starts (B, 3); goal (3,); reached_step (B,) (-1: never);
    path_length, min_distance, final_goal_error, mean_squared_jerk (B,) (NaN jerk for T < 3);
    warnings: ``check_problem``'s; policy: the ``MetricPolicy`` rolled out (for figures);
    seconds: wall time of the rollout, compile included. guidance: "geodesic" or "none";
    guidance_info: the guidance's r (policy and world units), grid resolution, grid and map
    build times (empty for "none"). closest_cloud_approach (B,): each trajectory's closest
    approach to the full-resolution cloud (world units, cKDTree), or None without a cloud.
    """

    trajectories: np.ndarray
    starts: np.ndarray
    goal: np.ndarray
    reached_step: np.ndarray
    path_length: np.ndarray
    min_distance: np.ndarray
    final_goal_error: np.ndarray
    mean_squared_jerk: np.ndarray
    steps: int
    dt: float
    integrator: str
    goal_tolerance: float
    robot_radius: float
    config: PolicyConfig
    warnings: tuple[str, ...]
    policy: MetricPolicy
    seconds: float
    guidance: str = "none"
    guidance_info: dict = dataclasses.field(default_factory=dict)
    closest_cloud_approach: np.ndarray | None = None

    @property
    def collided(self) -> np.ndarray:
        return self.min_distance < self.robot_radius

    def summary(self) -> dict:
        reached, dt = self.reached_step, self.dt
        straight = np.linalg.norm(self.starts - self.goal, axis=-1)
        return {
            "reached_fraction": float(np.mean(reached >= 0)),
            "collision_fraction": float(np.mean(self.collided)),
            "success_fraction": float(np.mean((reached >= 0) & ~self.collided)),
            "min_distance": float(self.min_distance.min()),
            "mean_path_length": float(self.path_length.mean()),
            "mean_path_ratio": float(np.mean(self.path_length / np.maximum(straight, 1e-12))),
            "mean_time_to_goal": float(np.mean(reached[reached >= 0]) * dt) if np.any(reached >= 0) else None,
            "mean_squared_jerk": float(np.nanmean(self.mean_squared_jerk)),
            "closest_cloud_approach": (
                None if self.closest_cloud_approach is None else float(self.closest_cloud_approach.min())
            ),
        }

    def per_trajectory(self) -> dict:
        return {
            "start": self.starts.tolist(),
            "reached_step": self.reached_step.tolist(),
            "path_length": self.path_length.tolist(),
            "min_distance": self.min_distance.tolist(),
            "final_goal_error": self.final_goal_error.tolist(),
            "mean_squared_jerk": self.mean_squared_jerk.tolist(),
            "closest_cloud_approach": (
                None if self.closest_cloud_approach is None else self.closest_cloud_approach.tolist()
            ),
        }

    def settings(self) -> dict:
        """The settings the rollouts ran with (JSON-ready)."""
        return {
            "steps": int(self.steps),
            "dt": float(self.dt),
            "integrator": self.integrator,
            "goal_tolerance": float(self.goal_tolerance),
            "robot_radius": float(self.robot_radius),
            "policy_config": {k: getattr(self.config, k) for k in self.config.__dataclass_fields__},
            "policy": self.policy_record(),
        }

    def policy_record(self) -> dict:
        """Which policy ran: its name, base DS, frame, the metric's sides and (guided) the
        guidance's r, config and build times."""
        guided = self.guidance == "geodesic"
        return {
            "name": "geodesic-guided metric policy" if guided else "paper metric policy (attractor base)",
            "guidance": self.guidance,
            "base": "geodesic" if guided else "attractor",
            "frame": self.config.frame,
            "metric_sides": self.policy.sides,  # "both": the paper's metric; "approach": approach only
            **self.guidance_info,
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``trajectories.npz``."""
        return {
            "trajectories": self.trajectories,
            "starts": self.starts,
            "goal": self.goal,
            "reached_step": self.reached_step,
            "path_length": self.path_length,
            "min_distance": self.min_distance,
            "dt": np.asarray(self.dt),
        }


def policy_grid(
    field: Any, lower, upper, *, config: PolicyConfig | None = None, guidance_config: GuidanceConfig | None = None
) -> GuidanceGrid:
    """The ``GuidanceGrid`` of ``field`` over the box [lower, upper] (world units), in the frame
    of ``config`` (``PolicyConfig.frame``): build it once per field and pass it to every
    ``compute_rollouts`` call of that field (one grid serves every goal)."""
    config = config or PolicyConfig()
    guidance_config = guidance_config or GuidanceConfig()
    scale = field_frame_scale(field) if config.frame == "field" else None
    return guidance_grid(
        field,
        np.asarray(lower, np.float64),
        np.asarray(upper, np.float64),
        resolution=guidance_config.resolution,
        frame_scale=1.0 if scale is None else float(np.asarray(scale)),
    )


def _default_box(starts: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.vstack([starts, goal[None]])
    lo, hi = pts.min(0), pts.max(0)
    pad = GUIDANCE_BOX_PAD * max(float(np.max(hi - lo)), 1e-6)
    return lo - pad, hi + pad


def compute_rollouts(
    field: Any,
    goal,
    starts,
    *,
    config: PolicyConfig | None = None,
    steps: int = 1000,
    dt: float = 0.01,
    integrator: str = "rk4",
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    robot_radius: float = DEFAULT_ROBOT_RADIUS,
    guidance: str = "geodesic",
    guidance_config: GuidanceConfig | None = None,
    grid: GuidanceGrid | None = None,
    box=None,
    cloud=None,
    progress_fn=None,
) -> RolloutOutcome:
    """Rolls the metric-modulated policy of ``field`` out from ``starts`` ((3,) or (B, 3))
    towards ``goal`` (3,) and evaluates the trajectories (see ``RolloutOutcome``).

    guidance: the base DS, "geodesic" (default: ``make_guided_policy``, around obstacles,
    settings ``guidance_config``) or "none" (the paper's straight-line attractor, unchanged).
    The guided policy needs a ``GuidanceGrid``: ``grid`` (from ``policy_grid``; reuse one per
    field across goals), else one sampled over ``box`` = (lower, upper) world units, else over
    the starts and goal grown by ``GUIDANCE_BOX_PAD``. cloud (N, 3), if given: the
    full-resolution cloud; every trajectory's closest approach to it is measured
    (``closest_cloud_approach``).

    Raises ValueError for a goal that is not 3 finite numbers or an unknown guidance,
    ``GoalUnreachableError`` (guided) when the goal is in an obstacle or no start can reach
    it, and FloatingPointError when the rollout produces non-finite states (a corrupt field).
    progress_fn(done, total): called from inside the compiled rollout (``rollout``'s progress_fn)."""
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {goal.tolist()}")
    if guidance not in GUIDANCE_CHOICES:
        raise ValueError(f"guidance must be one of {GUIDANCE_CHOICES}, got {guidance!r}")
    starts = np.atleast_2d(np.asarray(starts, np.float64))
    config = config or PolicyConfig()
    info: dict = {}
    if guidance == "geodesic":
        guidance_config = guidance_config or GuidanceConfig()
        if grid is None:
            lower, upper = _default_box(starts, goal) if box is None else box
            grid = policy_grid(field, lower, upper, config=config, guidance_config=guidance_config)
        t0 = time.perf_counter()
        policy = make_guided_policy(field, goal, grid=grid, config=config, guidance=guidance_config, starts=starts)
        r = float(np.asarray(policy.base.clearance))
        info = {
            "guidance_config": guidance_config.to_dict(),
            "r_world": r,
            "r_policy": r / grid.frame_scale,
            "grid_resolution": list(grid.values.shape),
            "grid_build_s": float(grid.seconds),
            "map_build_s": time.perf_counter() - t0,
        }
    else:
        policy = make_policy(field, jnp.asarray(goal, jnp.float32), config=config)
    warnings = check_problem(policy, starts, goal_tolerance=goal_tolerance)
    t0 = time.perf_counter()
    result = jax.block_until_ready(
        rollout(
            policy,
            jnp.asarray(starts, jnp.float32),
            steps=steps,
            dt=dt,
            integrator=integrator,
            goal_tolerance=goal_tolerance,
            progress_fn=progress_fn,
        )
    )
    seconds = time.perf_counter() - t0
    traj = np.asarray(result.trajectories)
    if not np.all(np.isfinite(traj)):
        raise FloatingPointError("the rollout produced non-finite states; the UDF may be corrupt")
    jerk = np.asarray(mean_squared_jerk(result.trajectories, dt)) if steps >= 3 else np.full(len(starts), np.nan)
    return RolloutOutcome(
        trajectories=traj,
        starts=starts,
        goal=goal,
        reached_step=np.asarray(result.reached_step),
        path_length=np.asarray(result.path_length),
        min_distance=np.asarray(result.min_distance),
        final_goal_error=np.asarray(result.final_goal_error),
        mean_squared_jerk=jerk,
        steps=int(steps),
        dt=float(dt),
        integrator=integrator,
        goal_tolerance=float(goal_tolerance),
        robot_radius=float(robot_radius),
        config=config,
        warnings=tuple(warnings),
        policy=policy,
        seconds=seconds,
        guidance=guidance,
        guidance_info=info,
        closest_cloud_approach=None if cloud is None else closest_approach(traj, cloud),
    )


__all__ = [
    "DEFAULT_GOAL_TOLERANCE",
    "DEFAULT_MIN_START_CLEARANCE",
    "DEFAULT_ROBOT_RADIUS",
    "GUIDANCE_CHOICES",
    "RolloutOutcome",
    "START_GOAL_DISTANCE_TOLERANCES",
    "compute_rollouts",
    "policy_grid",
]
