"""Joint velocities from the task-space policy: damped least squares, whole-arm avoidance,
joint-limit avoidance and hard joint limits.

One weighted least-squares problem covers both modes. For a configuration q with
end-effector Jacobian J_e (3, n), the policy's (paper's) modulated velocity at the end
effector x'_e = [I - w u u^T] g_base(x_e), and link spheres i with Jacobians J_i (3, n):

    q' = argmin  |J_e q' - x'_e|^2  +  sum_i c_i (u_i^T J_i q')^2  +  lambda^2 |q' - q'_0|^2

    (J_e^T J_e + sum_i c_i a_i a_i^T + lambda^2 I) q' = J_e^T x'_e + lambda^2 q'_0,   a_i = J_i^T u_i

* ``avoidance="ee"`` (the paper) drops the sphere terms (c_i = 0). Then, by the push-through
  identity, q' = J^+ x'_e + (I - J^+ J) q'_0 with J^+ = J^T (J J^T + lambda^2 I)^-1: exactly the
  damped least-squares pseudoinverse plus the null-space term (``damped_pseudoinverse``).
* ``avoidance="whole_arm"`` (beyond the paper) adds, for every link sphere, the obstacle part
  of the paper's metric, G_i - I = f_blow(d_i) u_i u_i^T, with d_i = f(c_i) - r_i the field at the
  sphere centre minus its radius and u_i the field's unit gradient there, and desired sphere
  velocity x'_i = 0: the RMP-style pullback (sum J_i^T G_i J_i + ...)^-1 sum J_i^T G_i x'_i with, for
  the spheres, zero desired motion along the normal. Far from obstacles c_i -> 0 and the
  controller is exactly the paper's; near one, moving sphere i along its normal costs
  c_i ~ eta k / d_i^4, so the arm's remaining freedom (its null space, then the end-effector
  task itself) keeps the sphere from closing in, as the paper's metric does for the end
  effector. The weight is c_i = min(eta f_blow(d_i), cap) * gate_i with a one-sided gate
  gate_i = sigmoid(-d'_i / s), d'_i = u_i^T J_i q' the sphere's approach rate under the current
  solution (first the end-effector-only one, then each of ``gate_iterations`` re-solves; a
  gate never closes once open): only spheres that approach a surface are held, so a link
  may still move away, as RMPflow's collision metric is active only while approaching.
  Rejected alternatives: the full G_i = I + f_blow u_i u_i^T with x'_i = 0 charges every link
  motion everywhere, which fights the end-effector task in free space; the policy's own
  modulated velocity at each sphere pulls every link towards the end-effector goal.
* ``q'_0`` keeps joints off their limits: q'_0j = -k_lim z_j^3 h_j, z_j = (q_j - mid_j) / h_j,
  h_j half the range (negligible mid-range, k_lim h_j at a limit). The lambda^2 term steers
  exactly the directions no task constrains towards it.
* Joint saturation (``saturation_passes``): a joint whose rate would carry it past a position
  limit within dt is held at its largest admissible rate and the system is re-solved for the
  others, so they take over its share of the tasks instead of the clip simply losing it.

The policy's frame (``PolicyConfig.frame``): the end effector's weight is the policy's own
(``MetricPolicy.weight``: k, beta, eps applied to f / frame_scale, and a guided policy's goal
relaxation) on the policy's sides (``MetricPolicy.sides``: a guided policy's approach-only
metric), so x'_e is exactly the task-space policy's velocity at x_e; a sphere's f_blow is
taken at d_i / frame_scale likewise.

f_blow reaches 1e6 at 3 cm with the paper's k = 20, beta = 100 (world frame), so in float32 a sphere's
weight eta f_blow is capped at ``metric_cap`` (the normal speed left at contact is about
1 / (1 + cap) of the unconstrained one) to keep the n x n solve well conditioned: measured on
the Panda with a sphere 2 mm from an obstacle, the float32 solution differs from float64 by
0.07% at cap 1e3, 1.8% at 1e4 (the default), 11% at 1e5 and 37% at 1e6. The solve is an
unrolled, Jacobi-scaled Cholesky factorisation (n is static and at most 7 here), which
vectorises over the batch.

eta (``link_weight``) sets where link avoidance starts to outweigh the end-effector task
(eta f_blow(d) = 1): d = 0.115 m for eta = 1, 0.068 m for the default 1e-3. Measured on the
planar arm against six sphere obstacles (600 steps; three passable, two that block every
motion to the goal, one touching the start pose): eta = 1 kept 8 cm of clearance but stalled
short of the goal in all three passable cases; eta = 1e-3 reached the goal in all three with
4.5-5.1 cm clearance (end-effector-only control: +0.7, -1.7 and +2.5 cm) and stopped clear
of the two blocking obstacles, which end-effector-only control penetrated by 9 cm.

Hard limits, after the solve: the whole velocity is scaled by one factor so that every
|q'_j| <= v_max_j (the direction, hence the end-effector path, is kept), then each joint's rate is
clipped so that q + dt q' stays within [q_lower, q_upper].
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from vger_jax.arm.kinematics import ArmKinematics, forward_kinematics
from vger_jax.arm.model import Arm
from vger_jax.numerics import safe_normalize
from vger_jax.policy.metric import MetricPolicy, blow_up, distance_and_gradient, modulate

AVOIDANCE = ("whole_arm", "ee")


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The joint-space controller's settings (see the module docstring for the equations)."""

    avoidance: str = "whole_arm"  # "whole_arm": metric at every link sphere too; "ee": the paper (end effector only)
    damping: float = 0.05  # lambda of the damped least squares, m/rad (lambda^2 regularises J^T J)
    limit_gain: float = 1.0  # k_lim, joint-limit avoidance rate in the null space, 1/s
    link_weight: float = 1e-3  # eta, weight of every link sphere's metric term relative to the end-effector task
    metric_cap: float = 1e4  # upper bound of a sphere's weight eta f_blow in the solve (float32 conditioning)
    approach_speed: float = 0.01  # width of the one-sided gate on a sphere's approach speed, m/s
    gate_iterations: int = 2  # re-solves that update which spheres approach (static: unrolled)
    saturation_passes: int = 2  # re-solves with joints at a position limit held there (static: unrolled)


@struct.dataclass
class ArmController:
    """The controller as a pytree: the task-space policy and the gains are leaves (so
    ``jax.grad`` reaches them); ``avoidance`` and the re-solve counts are static (they
    change the program). See ``ArmConfig`` for each field's meaning.

    policy: a ``MetricPolicy`` (field, base DS, k, beta, eps) in the world frame, m;
    damping: () m/rad; limit_gain: () 1/s; link_weight: (); metric_cap: ();
    approach_speed: () m/s.
    """

    policy: MetricPolicy
    damping: jax.Array
    limit_gain: jax.Array
    link_weight: jax.Array
    metric_cap: jax.Array
    approach_speed: jax.Array
    avoidance: str = struct.field(pytree_node=False, default="whole_arm")
    gate_iterations: int = struct.field(pytree_node=False, default=2)
    saturation_passes: int = struct.field(pytree_node=False, default=2)

    def with_goal(self, goal: jax.Array) -> ArmController:
        return self.replace(policy=self.policy.with_goal(goal))  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)


def make_controller(policy: MetricPolicy, config: ArmConfig | None = None) -> ArmController:
    """An ``ArmController`` around ``policy`` with the settings of ``config``."""
    config = config or ArmConfig()
    if config.avoidance not in AVOIDANCE:
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {config.avoidance!r}")
    for name in ("gate_iterations", "saturation_passes"):
        value = getattr(config, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
            raise ValueError(f"ArmConfig.{name} must be an int >= 0, got {value!r}")
    for name in ("damping", "metric_cap", "approach_speed"):
        if not getattr(config, name) > 0:
            raise ValueError(f"ArmConfig.{name} must be > 0, got {getattr(config, name)}")
    for name in ("limit_gain", "link_weight"):
        if not getattr(config, name) >= 0:
            raise ValueError(f"ArmConfig.{name} must be >= 0, got {getattr(config, name)}")
    dtype = jnp.asarray(policy.goal).dtype
    as_array = lambda v: jnp.asarray(v, dtype)
    return ArmController(
        policy=policy,
        damping=as_array(config.damping),
        limit_gain=as_array(config.limit_gain),
        link_weight=as_array(config.link_weight),
        metric_cap=as_array(config.metric_cap),
        approach_speed=as_array(config.approach_speed),
        avoidance=config.avoidance,
        gate_iterations=config.gate_iterations,
        saturation_passes=config.saturation_passes,
    )


def solve_spd(matrix: jax.Array, rhs: jax.Array) -> jax.Array:
    """x with A x = b for symmetric positive definite A (..., n, n), b (..., n).

    Unrolled Cholesky (n static): elementwise operations over the batch, no LAPACK call,
    so it fuses on GPUs and vectorises under vmap. A is first scaled symmetrically to unit
    diagonal (Jacobi), which removes the spread between the joints' scales (a Panda's wrist
    columns are small next to heavily weighted shoulder terms); pivots are floored at
    n * eps of the unit diagonal, so rounding never takes a square root of a negative number.
    """
    n = matrix.shape[-1]
    eps = jnp.finfo(matrix.dtype).eps
    diagonal = jnp.diagonal(matrix, axis1=-2, axis2=-1)
    scale = jax.lax.rsqrt(jnp.maximum(diagonal, jnp.finfo(matrix.dtype).tiny))  # (..., n)
    scaled = matrix * scale[..., :, None] * scale[..., None, :]
    rhs = rhs * scale
    a = lambda i, j: scaled[..., i, j]
    lower: list[list[Any]] = [[None] * n for _ in range(n)]
    for j in range(n):
        pivot = a(j, j) - sum((lower[j][k] ** 2 for k in range(j)), jnp.zeros_like(a(j, j)))
        lower[j][j] = jnp.sqrt(jnp.maximum(pivot, n * eps))
        for i in range(j + 1, n):
            partial = a(i, j) - sum((lower[i][k] * lower[j][k] for k in range(j)), jnp.zeros_like(a(i, j)))
            lower[i][j] = partial / lower[j][j]
    y: list[Any] = [None] * n
    for i in range(n):
        y[i] = (rhs[..., i] - sum((lower[i][k] * y[k] for k in range(i)), jnp.zeros_like(rhs[..., i]))) / lower[i][i]
    x: list[Any] = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((lower[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(y[i]))) / lower[i][i]
    return jnp.stack(x, -1) * scale


def damped_pseudoinverse(jacobian: jax.Array, damping) -> jax.Array:
    """J^+ = J^T (J J^T + lambda^2 I)^-1, (..., n, m) for J (..., m, n); finite at singularities."""
    m = jacobian.shape[-2]
    gram = jacobian @ jnp.swapaxes(jacobian, -1, -2) + damping**2 * jnp.eye(m, dtype=jacobian.dtype)
    return jnp.swapaxes(jnp.linalg.solve(gram, jacobian), -1, -2)


def limit_avoidance_velocity(arm: Arm, q: jax.Array, gain: jax.Array) -> jax.Array:
    """q'_0 (..., n) rad/s: -gain z^3 h, z = (q - mid) / h, h = half range; pushes joints off
    their limits, strongly only near them."""
    lower, upper = arm.q_lower.astype(q.dtype), arm.q_upper.astype(q.dtype)
    half = 0.5 * (upper - lower)
    z = (q - 0.5 * (upper + lower)) / half
    return -gain * z**3 * half


def solve_saturated(
    arm: Arm,
    q: jax.Array,
    matrix: jax.Array,
    rhs: jax.Array,
    dt: jax.Array,
    passes: int,
    solution: jax.Array | None = None,
) -> jax.Array:
    """Solves A q' = b (or takes its given ``solution``), then re-solves ``passes`` times
    with every joint whose rate would carry it past a position limit within dt held at its
    largest admissible rate, so the free joints take over its share of the tasks (joint
    saturation, as in SNS methods).

    A (n, n) SPD, b (n,), q (n,) rad, dt s. Held joints j get q'_j = v_j and the free ones
    solve A_ff q'_f = b_f - A_fs v_s, written with masks so the shapes stay static.
    """
    lower, upper = arm.q_lower.astype(q.dtype), arm.q_upper.astype(q.dtype)
    lo_rate, hi_rate = (lower - q) / dt, (upper - q) / dt
    qdot = solve_spd(matrix, rhs) if solution is None else solution
    held = jnp.zeros(q.shape, bool)
    for _ in range(passes):
        held = held | (qdot < lo_rate) | (qdot > hi_rate)
        value = jnp.where(held, jnp.clip(qdot, lo_rate, hi_rate), 0.0)
        free = (~held).astype(matrix.dtype)
        reduced = free[:, None] * matrix * free[None, :] + jnp.diag(1.0 - free)
        reduced_rhs = free * (rhs - matrix @ value) + value
        qdot = solve_spd(reduced, reduced_rhs)
    return qdot


def enforce_limits(arm: Arm, q: jax.Array, qdot: jax.Array, dt: jax.Array) -> jax.Array:
    """q' (..., n) made to respect |q'_j| <= v_max_j (one common scale factor) and
    q + dt q' within the position limits (per-joint clip). q (..., n) rad, dt s."""
    vmax = arm.velocity_limit.astype(qdot.dtype)
    excess = jnp.max(jnp.abs(qdot) / vmax, axis=-1, keepdims=True)
    qdot = qdot / jnp.maximum(excess, 1.0)
    lower, upper = arm.q_lower.astype(q.dtype), arm.q_upper.astype(q.dtype)
    return jnp.clip(qdot, (lower - q) / dt, (upper - q) / dt)


@struct.dataclass
class ControlStep:
    """What one control step saw and commanded, for one configuration.

    kinematics: ``ArmKinematics`` at q (world frame);
    qdot: (n,) rad/s, the limited joint velocity; qdot_unlimited: (n,) before the limits;
    ee_velocity: (3,) m/s, the policy's modulated velocity at the end effector;
    ee_distance: () m, the field at the end effector;
    sphere_distance: (S,) m, the field at each sphere centre minus its radius.
    """

    kinematics: ArmKinematics
    qdot: jax.Array
    qdot_unlimited: jax.Array
    ee_velocity: jax.Array
    ee_distance: jax.Array
    sphere_distance: jax.Array


def joint_velocity(arm: Arm, controller: ArmController, q: jax.Array, dt: jax.Array) -> ControlStep:
    """One control step at a single configuration q (n,) rad with control period dt (s).

    Evaluates the distance field once at the S sphere centres and the end effector (one
    batched value-and-gradient), builds and solves the weighted least-squares problem of
    the module docstring, then applies the hard limits. vmap it over configurations.
    """
    policy = controller.policy
    kin = forward_kinematics(arm, q)
    dtype = q.dtype
    points = jnp.concatenate([kin.sphere_positions, kin.ee_position[None]], 0)
    distance, gradient = distance_and_gradient(policy.field, points)
    distance, gradient = distance.astype(dtype), gradient.astype(dtype)
    normal, _ = safe_normalize(gradient)
    k, beta, eps = (jnp.asarray(v, dtype) for v in (policy.k, policy.beta, policy.eps))
    # The policy's frame (``PolicyConfig.frame``): k, beta, eps act on f / frame_scale, as in
    # ``MetricPolicy.weight``; the end effector's weight is that method's (with the goal
    # relaxation of a guided policy), so it follows exactly the task-space policy.
    frame_scale = jnp.asarray(policy.frame_scale, dtype)

    x_e, u_e, f_e = kin.ee_position, normal[-1], distance[-1]
    ee_velocity = modulate(policy.base(x_e).astype(dtype), u_e, policy.weight(x_e, f_e).astype(dtype), policy.sides)
    jac_e = kin.ee_jacobian
    damping2 = controller.damping.astype(dtype) ** 2
    qdot0 = limit_avoidance_velocity(arm, q, controller.limit_gain.astype(dtype))
    matrix = jac_e.T @ jac_e + damping2 * jnp.eye(arm.n_joints, dtype=dtype)
    rhs = jac_e.T @ ee_velocity + damping2 * qdot0

    sphere_distance = distance[:-1] - arm.sphere_radius.astype(dtype)
    qdot_free = solve_spd(matrix, rhs)  # the end-effector-only solution (the paper's)
    if controller.avoidance == "whole_arm":
        # blow_up's cap is a NumPy float64 scalar, which would widen float32 under x64.
        f_blow = blow_up(sphere_distance / frame_scale, k, beta, eps).astype(dtype)
        weight = jnp.minimum(controller.link_weight.astype(dtype) * f_blow, controller.metric_cap.astype(dtype))  # (S,)
        normal_rows = jnp.einsum("si,sin->sn", normal[:-1], kin.sphere_jacobians)  # a_i^T = u_i^T J_i, (S, n)
        scale = controller.approach_speed.astype(dtype)
        gate = jnp.zeros_like(weight)
        for _ in range(controller.gate_iterations + 1):
            # d_i' = u_i^T J_i q': negative when sphere i approaches its nearest surface.
            gate = jnp.maximum(gate, jax.nn.sigmoid(-(normal_rows @ qdot_free) / scale))
            gated = matrix + jnp.einsum("s,sn,sm->nm", weight * gate, normal_rows, normal_rows)
            qdot_free = solve_spd(gated, rhs)
        matrix = gated
    elif controller.avoidance != "ee":
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {controller.avoidance!r}")
    if controller.saturation_passes:
        qdot_free = solve_saturated(arm, q, matrix, rhs, dt, controller.saturation_passes, solution=qdot_free)
    qdot = enforce_limits(arm, q, qdot_free, dt)
    return ControlStep(
        kinematics=kin,
        qdot=qdot,
        qdot_unlimited=qdot_free,
        ee_velocity=ee_velocity,
        ee_distance=f_e,
        sphere_distance=sphere_distance,
    )


__all__ = [
    "AVOIDANCE",
    "ArmConfig",
    "ArmController",
    "ControlStep",
    "damped_pseudoinverse",
    "enforce_limits",
    "joint_velocity",
    "limit_avoidance_velocity",
    "make_controller",
    "solve_spd",
    "solve_saturated",
]
