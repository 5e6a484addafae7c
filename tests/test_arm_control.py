"""The joint-space controller: the solve, the DLS equivalence, limits, singularities, precision."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.arm import (
    ArmConfig,
    damped_pseudoinverse,
    enforce_limits,
    forward_kinematics,
    joint_velocity,
    limit_avoidance_velocity,
    load_arm,
    make_controller,
    solve_spd,
)
from vger_jax.policy import PolicyConfig, make_policy, sphere

SOLVE_TOL = 1e-10  # relative, float64 unrolled Cholesky vs numpy
# rad/s, float32 weighted solve vs the explicit pseudoinverse formula: float32 rounding amplified
# by cond(J J^T + damping^2 I) ~ 260 at the test's configuration; measured 5.0e-6 with MJX's
# Jacobian, 1.03e-5 with the chain's (the default; each within 1e-5 of float64, where the two
# agree to 2e-14)
DLS_TOL = 2e-5
PRECISION_TOL = 1e-4  # relative, float32 whole-arm solve at contact vs the same in float64 (measured 7e-7)

_step = jax.jit(joint_velocity)
_fk = jax.jit(forward_kinematics)
_pinv = jax.jit(damped_pseudoinverse)
FAR = ([5.0, 5.0, 5.0], 0.1)  # an obstacle far outside every arm's reach: free space


def _controller(goal, obstacle=FAR, dtype=jnp.float32, **config):
    field = sphere(jnp.asarray(obstacle[0], dtype), jnp.asarray(obstacle[1], dtype))
    policy = make_policy(field, jnp.asarray(goal, dtype), config=PolicyConfig(gain=2.0, max_speed=0.5))
    return make_controller(policy, ArmConfig(**config))


@pytest.mark.parametrize("n", [3, 7])
def test_unrolled_cholesky_solves_spd_systems(x64, n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(5, n, n))
    matrix = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(n)
    rhs = rng.normal(size=(5, n))
    x = np.asarray(solve_spd(jnp.asarray(matrix), jnp.asarray(rhs)))
    np.testing.assert_allclose(x, np.linalg.solve(matrix, rhs[..., None])[..., 0], rtol=SOLVE_TOL, atol=SOLVE_TOL)


def test_end_effector_mode_is_the_damped_pseudoinverse_with_null_space_term():
    arm = load_arm("planar3")
    q = jnp.asarray([0.3, 0.9, 0.9], jnp.float32)
    goal = [0.4, 0.2, 0.05]  # off the plane: the z row of J is zero, damping handles it
    controller = _controller(goal, avoidance="ee", limit_gain=2.0)
    step = _step(arm, controller, q, jnp.float32(0.01))
    jac = _fk(arm, q).ee_jacobian
    pinv = _pinv(jac, controller.damping)
    qdot0 = limit_avoidance_velocity(arm, q, controller.limit_gain)
    expected = pinv @ step.ee_velocity + (jnp.eye(3) - pinv @ jac) @ qdot0
    np.testing.assert_allclose(step.qdot_unlimited, expected, atol=DLS_TOL)
    # Far from obstacles the two modes agree (the link terms vanish).
    whole = _step(arm, _controller(goal, avoidance="whole_arm", limit_gain=2.0), q, jnp.float32(0.01))
    np.testing.assert_allclose(whole.qdot_unlimited, step.qdot_unlimited, atol=DLS_TOL)


@pytest.mark.parametrize("name, q", [("planar3", [0.0, 0.0, 0.0]), ("panda", [0.0] * 7)])
def test_singular_configurations_stay_finite(name, q):
    """Planar arm stretched out (goal beyond it along the arm, and sideways off the plane)
    and the Panda at q = 0 (joints 1, 3, 5, 7 aligned pairs): damping keeps q' finite."""
    arm = load_arm(name)
    q = jnp.clip(jnp.asarray(q, jnp.float32), arm.q_lower, arm.q_upper)
    for goal in ([2.0, 0.0, 0.0], [0.5, 0.0, 0.8]):
        step = _step(arm, _controller(goal), q, jnp.float32(0.01))
        assert np.all(np.isfinite(step.qdot_unlimited))
        assert np.all(np.abs(step.qdot) <= arm.velocity_limit + 1e-6)


def test_enforce_limits_respects_velocity_and_position_limits():
    arm = load_arm("panda")
    rng = np.random.default_rng(0)
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    q = rng.uniform(lower, upper, (256, 7))
    q[:32] = lower  # at the limits exactly
    q[32:64] = upper
    qdot = rng.normal(scale=20.0, size=(256, 7))
    dt = 0.05
    limited = np.asarray(
        enforce_limits(arm, jnp.asarray(q, jnp.float32), jnp.asarray(qdot, jnp.float32), jnp.float32(dt))
    )
    assert np.all(np.abs(limited) <= np.asarray(arm.velocity_limit) + 1e-5)
    after = q + dt * limited
    assert np.all(after >= lower - 1e-5) and np.all(after <= upper + 1e-5)
    # Within the limits, a velocity that needs no limiting is left alone.
    small = 0.01 * np.ones((1, 7))
    mid = 0.5 * (lower + upper)[None]
    np.testing.assert_allclose(
        enforce_limits(arm, jnp.asarray(mid, jnp.float32), jnp.asarray(small, jnp.float32), jnp.float32(dt)),
        small,
        atol=1e-7,
    )


def test_whole_arm_solve_is_accurate_in_float32_at_contact():
    """A link sphere 2 mm from an obstacle: the sphere term is at its cap (1e4), and the
    float32 solve still agrees with the same step computed in float64."""
    q = np.array([0.4, 0.9, 0.7])
    goal = [0.2, 0.75, 0.0]  # pulls the elbow towards the obstacle
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        with jax.enable_x64(dtype == jnp.float64):
            arm = load_arm("planar3", dtype=dtype)
            elbow = np.asarray(_fk(arm, jnp.asarray(q, dtype)).sphere_positions[2], np.float64)
            radius = float(arm.sphere_radius[2])
            obstacle = (elbow + np.array([0.0, radius + 0.002 + 0.05, 0.0]), 0.05)
            step = _step(arm, _controller(goal, obstacle, dtype=dtype), jnp.asarray(q, dtype), jnp.asarray(0.01, dtype))
            assert step.qdot.dtype == dtype
            assert float(step.sphere_distance[2]) == pytest.approx(0.002, abs=1e-5)
            out[dtype] = np.asarray(step.qdot_unlimited, np.float64)
    reference = out[jnp.float64]
    assert np.linalg.norm(out[jnp.float32] - reference) <= PRECISION_TOL * np.linalg.norm(reference)


def test_make_controller_rejects_bad_settings():
    field = sphere([5.0, 5.0, 5.0], 0.1)
    policy = make_policy(field, jnp.zeros(3))
    with pytest.raises(ValueError, match="avoidance"):
        make_controller(policy, ArmConfig(avoidance="links"))
    with pytest.raises(ValueError, match="damping"):
        make_controller(policy, ArmConfig(damping=0.0))
    with pytest.raises(ValueError, match="gate_iterations"):
        make_controller(policy, ArmConfig(gate_iterations=-1))
