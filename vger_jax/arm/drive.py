"""An arm driven by a task-space policy from a batch of starts, evaluated: one value.

``compute_arm_rollouts(arm, field, goal, starts)`` builds the metric policy of ``field``,
checks the problem (goal out of reach, starts already in contact), rolls the arm out with the
chosen avoidance mode (and, to compare, the other one) and measures each run: link-sphere
clearance against the training points (or the field), the end-effector path against the
task-space trajectory, joint-limit counts. It returns an ``ArmOutcome``; no files, no figures
(``vger_jax.commands.arm`` writes and draws).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.arm.control import AVOIDANCE, ArmConfig, make_controller
from vger_jax.arm.kinematics import forward_kinematics
from vger_jax.arm.metrics import (
    limit_violations,
    path_deviation,
    sphere_clearance_series,
    task_space_reference,
    tracking_summary,
)
from vger_jax.arm.model import Arm, closest_reachable
from vger_jax.arm.rollout import ArmRollout, arm_rollout
from vger_jax.policy.guidance import GuidanceConfig, make_guided_policy
from vger_jax.policy.metric import PolicyConfig, make_policy

# The task-space policy an arm follows unless told otherwise: slower than the point robot's.
DEFAULT_ARM_POLICY = PolicyConfig(gain=2.0, max_speed=0.5)
# Perturbed starts stay this share of each joint's range inside its limits.
START_LIMIT_MARGIN = 0.02
# The guided policy's grid covers the clearance points (or, without them, the goal, the
# end-effector starts and the arm's base) grown by this share of the box's largest side.
ARM_GUIDANCE_PAD = 0.15

_kinematics = jax.jit(forward_kinematics)


def arm_starts(arm: Arm, q0, batch: int, spread: float, seed: int) -> np.ndarray:
    """(batch, n) start configurations: q0 first, then q0 + U(-spread, spread) per joint,
    clipped into the limits (2% of each range inside them)."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    q0 = np.asarray(q0, np.float64)
    lower, upper = np.asarray(arm.q_lower, np.float64), np.asarray(arm.q_upper, np.float64)
    margin = START_LIMIT_MARGIN * (upper - lower)
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-spread, spread, (batch - 1, len(q0)))
    others = np.clip(q0 + jitter, lower + margin, upper - margin)
    return np.concatenate([q0[None], others], 0)


def _clearance(arm: Arm, spheres: np.ndarray, points, field) -> np.ndarray:
    if points is not None:
        return sphere_clearance_series(spheres, arm.sphere_radius, points=points)
    return sphere_clearance_series(spheres, arm.sphere_radius, field=field)


def run_metrics(result: ArmRollout, arm: Arm, clearance: np.ndarray, reference: np.ndarray, goal) -> dict:
    """{"summary", "per_trajectory"} of one mode's rollouts (JSON-ready)."""
    ee = np.asarray(result.ee_path)
    rows = []
    for b in range(ee.shape[0]):
        deviation = path_deviation(ee[b], reference[b], ee[b, 0], goal)
        limits = limit_violations(
            np.asarray(result.joints[b]),
            arm.q_lower,
            arm.q_upper,
            np.asarray(result.joint_velocities[b]),
            arm.velocity_limit,
        )
        rows.append(
            {
                "reached_step": int(result.reached_step[b]),
                "final_ee_error": float(result.final_ee_error[b]),
                "final_ee_position": ee[b, -1].tolist(),
                "min_sphere_clearance": clearance[b].min(0).tolist(),
                "min_clearance": float(clearance[b].min()),
                "min_ee_field_distance": float(result.min_ee_distance[b]),
                "path_vs_task_space": deviation,
                **limits,
            }
        )
    tracking = tracking_summary(
        None if result.tracking_error is None else np.asarray(result.tracking_error),
        None if result.velocity_tracking_error is None else np.asarray(result.velocity_tracking_error),
    )
    summary = {
        "reached_fraction": float(np.mean([r["reached_step"] >= 0 for r in rows])),
        "collision_fraction": float(np.mean([r["min_clearance"] < 0 for r in rows])),
        "min_clearance": float(min(r["min_clearance"] for r in rows)),
        "mean_final_ee_error": float(np.mean([r["final_ee_error"] for r in rows])),
        "mean_normalized_frechet_vs_task_space": float(
            np.mean([r["path_vs_task_space"]["normalized_frechet"] for r in rows])
        ),
        "position_limit_violations": int(sum(r["position_violations"] for r in rows)),
        "velocity_limit_violations": int(sum(r["velocity_violations"] for r in rows)),
        "tracking": tracking,
    }
    return {"summary": summary, "per_trajectory": rows}


@dataclasses.dataclass(frozen=True)
class ArmRun:
    """One avoidance mode's rollouts: the result, link clearance (B, T+1, S) m, the task-space
    reference path (B, T+1, 3), wall time (compile included) and ``run_metrics``."""

    mode: str
    result: ArmRollout
    clearance: np.ndarray
    reference: np.ndarray
    seconds: float
    metrics: dict


@dataclasses.dataclass(frozen=True)
class ArmOutcome:
    """What ``compute_arm_rollouts`` returns. ``runs``: mode -> ArmRun, the asked-for mode
    first; ``warnings``: problems found before the rollout; ``clearance_reference``: what the
    clearance was measured against."""

    arm: Arm
    goal: np.ndarray
    starts: np.ndarray
    runs: dict[str, ArmRun]
    avoidance: str
    steps: int
    dt: float
    dynamics: bool
    policy_config: PolicyConfig
    arm_config: ArmConfig
    reachable_point: np.ndarray
    reachable_distance: float
    warnings: tuple[str, ...]
    points: np.ndarray | None
    check_seconds: float
    guidance: str = "none"
    guidance_info: dict = dataclasses.field(default_factory=dict)

    def policy_record(self) -> dict:
        """Which task-space policy the end effector followed (as ``RolloutOutcome.policy_record``)."""
        guided = self.guidance == "geodesic"
        return {
            "name": "geodesic-guided metric policy" if guided else "paper metric policy (attractor base)",
            "guidance": self.guidance,
            "base": "geodesic" if guided else "attractor",
            "frame": self.policy_config.frame,
            **self.guidance_info,
        }

    @property
    def main(self) -> ArmRun:
        return self.runs[self.avoidance]

    @property
    def clearance_reference(self) -> str:
        return "training points (KD-tree)" if self.points is not None else "the UDF itself"

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``arm_trajectories.npz``: the main mode's, then the other's prefixed ``compare_``."""
        arrays = {"goal": self.goal, "starts": self.starts, "dt": np.asarray(self.dt)}
        for i, (mode, run) in enumerate(self.runs.items()):
            prefix = "" if i == 0 else "compare_"
            res = run.result
            arrays.update(
                {
                    f"{prefix}joints": np.asarray(res.joints),
                    f"{prefix}joint_velocities": np.asarray(res.joint_velocities),
                    f"{prefix}ee_path": np.asarray(res.ee_path),
                    f"{prefix}sphere_paths": np.asarray(res.sphere_paths),
                    f"{prefix}clearance": run.clearance,
                    f"{prefix}task_path": run.reference,
                }
            )
            if res.tracking_error is not None:
                arrays[f"{prefix}tracking_error"] = np.asarray(res.tracking_error)
            arrays[f"{prefix}mode"] = np.asarray(mode)
        return arrays


def check_arm_problem(
    arm: Arm,
    starts: np.ndarray,
    goal: np.ndarray,
    *,
    points=None,
    field=None,
    goal_tolerance: float = 0.01,
    name: str = "the arm",
) -> tuple[list[str], np.ndarray, float]:
    """(warnings, closest reachable point, its distance to the goal): a goal out of reach, or
    starts with a link sphere already inside the geometry."""
    warnings: list[str] = []
    reachable_point, reachable_distance = closest_reachable(arm, goal)
    if reachable_distance > goal_tolerance:
        warnings.append(
            f"goal {goal.tolist()} is out of reach of {name} at base {np.round(np.asarray(arm.base_position, np.float64), 4).tolist()}: the "
            f"closest reachable point found is {np.round(reachable_point, 4).tolist()} ({reachable_distance:.4g} m away); "
            "the arm stops near it"
        )
    start_spheres = np.asarray(_kinematics(arm, jnp.asarray(starts, jnp.float32)).sphere_positions)
    start_clearance = _clearance(arm, start_spheres, points, field)
    colliding = np.flatnonzero(start_clearance.min(-1) < 0)
    if len(colliding):
        warnings.append(
            f"{len(colliding)} of {len(starts)} start(s) already have a link sphere inside the geometry "
            f"(clearance down to {start_clearance.min():.4g} m); the metric cannot pull them out"
        )
    return warnings, reachable_point, reachable_distance


def compute_arm_rollouts(
    arm: Arm,
    field: Any,
    goal,
    starts,
    *,
    points=None,
    avoidance: str = "whole_arm",
    compare: bool = True,
    steps: int = 600,
    dt: float = 0.01,
    dynamics: bool = False,
    goal_tolerance: float = 0.01,
    policy_config: PolicyConfig | None = None,
    arm_config: ArmConfig | None = None,
    name: str | None = None,
    guidance: str = "geodesic",
    guidance_config: GuidanceConfig | None = None,
    box=None,
    progress_fn=None,
) -> ArmOutcome:
    """Drives ``arm`` from ``starts`` (B, n) rad with the metric policy of ``field`` towards
    ``goal`` (3,) m (see the module docstring). ``points`` (N, 3): the geometry clearance is
    measured against (default: the field itself). guidance: the task-space policy's base DS,
    "geodesic" (default; ``make_guided_policy`` with ``guidance_config``, its grid over
    ``box`` = (lower, upper) m or the points, the goal, the end-effector starts and the base,
    grown by ``ARM_GUIDANCE_PAD``) or "none" (the paper's attractor); the link spheres avoid
    the field in either (whole-arm avoidance). Raises ValueError for a bad goal, guidance or
    avoidance mode, ``GoalUnreachableError`` (guided) when no end-effector start can reach
    the goal, FloatingPointError when the rollout goes non-finite. progress_fn(done, total):
    called from inside the compiled rollouts, the modes one after the other (total = modes x steps)."""
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {np.asarray(goal).tolist()}")
    if avoidance not in AVOIDANCE:
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {avoidance!r}")
    starts = np.atleast_2d(np.asarray(starts, np.float64))
    policy_config = policy_config or DEFAULT_ARM_POLICY
    arm_config = arm_config or ArmConfig(avoidance=avoidance)
    if guidance not in ("geodesic", "none"):
        raise ValueError(f"guidance must be geodesic or none, got {guidance!r}")
    t0 = time.perf_counter()
    info: dict = {}
    if guidance == "geodesic":
        guidance_config = guidance_config or GuidanceConfig()
        ee_starts = np.asarray(_kinematics(arm, jnp.asarray(starts, jnp.float32)).ee_position, np.float64)
        if box is None:
            extra = [goal[None], ee_starts, np.asarray(arm.base_position, np.float64)[None]]
            pts = np.vstack(([np.asarray(points, np.float64).reshape(-1, 3)] if points is not None else []) + extra)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            lo, hi = pts.min(0), pts.max(0)
            pad = ARM_GUIDANCE_PAD * float(np.max(hi - lo))
            box = (lo - pad, hi + pad)
        policy = make_guided_policy(
            field, goal, lower=box[0], upper=box[1], config=policy_config, guidance=guidance_config, starts=ee_starts
        )
        r = float(np.asarray(policy.base.clearance))
        grid = policy.base.source.grid
        info = {
            "guidance_config": guidance_config.to_dict(),
            "r_world": r,
            "r_policy": r / grid.frame_scale,
            "grid_resolution": list(grid.values.shape),
            "grid_build_s": float(grid.seconds),
            "map_build_s": time.perf_counter() - t0 - float(grid.seconds),
        }
    else:
        policy = make_policy(field, jnp.asarray(goal, jnp.float32), config=policy_config)
    warnings, reachable_point, reachable_distance = check_arm_problem(
        arm, starts, goal, points=points, field=field, goal_tolerance=goal_tolerance, name=name or arm.spec.name
    )
    check_s = time.perf_counter() - t0

    modes = [avoidance] + ([m for m in AVOIDANCE if m != avoidance] if compare else [])

    def run(mode: str) -> ArmRun:
        k = modes.index(mode)
        hook = None
        if progress_fn is not None:
            report = progress_fn

            def on_one_bar(done: int, total: int) -> None:  # the modes one after the other on one bar
                report(k * int(steps) + done, len(modes) * int(steps))

            hook = on_one_bar
        config = arm_config if mode == arm_config.avoidance else dataclasses.replace(arm_config, avoidance=mode)
        controller = make_controller(policy, config)
        t = time.perf_counter()
        result = jax.block_until_ready(
            arm_rollout(
                arm,
                controller,
                jnp.asarray(starts, jnp.float32),
                steps=steps,
                dt=dt,
                dynamics=dynamics,
                goal_tolerance=goal_tolerance,
                progress_fn=hook,
            )
        )
        seconds = time.perf_counter() - t
        if not np.all(np.isfinite(np.asarray(result.joints))):
            raise FloatingPointError("the arm rollout produced non-finite joints; the UDF may be corrupt")
        clearance = _clearance(arm, np.asarray(result.sphere_paths), points, field)
        reference = task_space_reference(controller, np.asarray(result.ee_path)[:, 0], steps=steps, dt=dt)
        return ArmRun(mode, result, clearance, reference, seconds, run_metrics(result, arm, clearance, reference, goal))

    return ArmOutcome(
        arm=arm,
        goal=goal,
        starts=starts,
        runs={mode: run(mode) for mode in modes},
        avoidance=avoidance,
        steps=int(steps),
        dt=float(dt),
        dynamics=bool(dynamics),
        policy_config=policy_config,
        arm_config=arm_config,
        reachable_point=np.asarray(reachable_point),
        reachable_distance=float(reachable_distance),
        warnings=tuple(warnings),
        points=points,
        check_seconds=check_s,
        guidance=guidance,
        guidance_info=info,
    )


__all__ = [
    "ARM_GUIDANCE_PAD",
    "ArmOutcome",
    "ArmRun",
    "DEFAULT_ARM_POLICY",
    "arm_starts",
    "check_arm_problem",
    "compute_arm_rollouts",
    "run_metrics",
]
