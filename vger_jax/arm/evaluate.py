"""Whole-arm vs end-effector-only control on exact geometry: base placement and comparison.

``place_base`` finds a base pose from which the arm's home configuration is clear of the
geometry and the goal is within reach; ``compare_avoidance`` rolls both controllers out from
the same starts and reports, per controller, the link clearance against the exact geometry,
whether the goal was reached, and the joint-limit counts.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.arm.control import AVOIDANCE, ArmConfig, make_controller
from vger_jax.arm.kinematics import forward_kinematics
from vger_jax.arm.metrics import clearance_values, limit_violations
from vger_jax.arm.model import Arm, closest_reachable, yaw_quat
from vger_jax.arm.rollout import arm_rollout

_kinematics = jax.jit(forward_kinematics)


def place_base(
    arm: Arm,
    geometry: Any,
    goal,
    *,
    floor_height: float = 0.0,
    radii=(0.45, 0.55, 0.65),
    directions: int = 16,
    min_clearance: float = 0.03,
    goal_tolerance: float = 0.01,
) -> Arm:
    """The arm with its base on the floor (z = floor_height, m) facing ``goal`` (3,), at the
    first candidate around the goal (rings of ``radii`` m, ``directions`` bearings each)
    where every link sphere of the home configuration is at least ``min_clearance`` m from
    ``geometry`` (an exact field with ``.signed``; the floor itself is ignored for the base
    body, which stands on it) and the goal is within ``goal_tolerance`` of reachable.
    Raises ValueError when no candidate qualifies."""
    goal = np.asarray(goal, np.float64)
    home = jnp.asarray(arm.home, jnp.float32)
    for radius in radii:
        for k in range(directions):
            bearing = 2 * np.pi * k / directions
            position = np.array([goal[0] + radius * np.cos(bearing), goal[1] + radius * np.sin(bearing), floor_height])
            yaw = float(np.arctan2(goal[1] - position[1], goal[0] - position[0]))
            candidate = arm.with_base(jnp.asarray(position, jnp.float32), jnp.asarray(yaw_quat(yaw), jnp.float32))
            spheres = _kinematics(candidate, home).sphere_positions
            clearance = np.asarray(clearance_values(geometry, spheres)) - np.asarray(arm.sphere_radius)
            if clearance.min() < min_clearance:
                continue
            if closest_reachable(candidate, goal)[1] > goal_tolerance:
                continue
            return candidate
    raise ValueError(f"no base position around the goal {goal.tolist()} leaves the home configuration clear")


def compare_avoidance(
    arm: Arm,
    policy,
    q0,
    *,
    geometry: Any,
    steps: int = 600,
    dt: float = 0.01,
    goal_tolerance: float = 0.01,
    config: ArmConfig | None = None,
) -> dict:
    """Both controllers ("whole_arm", "ee") from the starts q0 (n,) or (B, n) rad with the
    task-space ``policy``; link clearance against ``geometry`` (signed where it has
    ``.signed``). Returns {mode: {"min_clearance": (B,) m over every sphere and step,
    "reached": (B,) bool, "final_ee_error": (B,) m, "position_violations": int,
    "velocity_violations": int}}."""
    config = config or ArmConfig()
    q0 = np.atleast_2d(np.asarray(q0, np.float64))
    out = {}
    for mode in AVOIDANCE:
        controller = make_controller(policy, _with_mode(config, mode))
        result = arm_rollout(
            arm,
            controller,
            jnp.asarray(q0, jnp.float32),
            steps=steps,
            dt=dt,
            goal_tolerance=goal_tolerance,
            clearance_field=geometry,
            record_spheres=False,
        )
        counts = limit_violations(result.joints, arm.q_lower, arm.q_upper, result.joint_velocities, arm.velocity_limit)
        out[mode] = {
            "min_clearance": np.asarray(result.min_sphere_clearance).min(-1),
            "reached": np.asarray(result.reached),
            "final_ee_error": np.asarray(result.final_ee_error),
            "position_violations": counts["position_violations"],
            "velocity_violations": counts["velocity_violations"],
        }
    return out


def _with_mode(config: ArmConfig, mode: str) -> ArmConfig:
    import dataclasses

    return dataclasses.replace(config, avoidance=mode)


__all__ = ["compare_avoidance", "place_base"]
