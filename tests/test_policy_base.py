"""Base dynamical systems: bounded, convergent attractors; a learned DS that fits
demonstrations and still converges to the goal by construction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.policy import (
    demonstration_pairs,
    fit_base_ds,
    goal_attractor,
    learned_base_ds,
    make_policy,
    rollout,
    saturate_speed,
    sphere,
)

SPEED_BOUND_SLACK = 1e-6  # relative: float32 rounding of v_max tanh(.)
GUARANTEE_ROUNDING = 1e-12  # float64 rounding of the projection, relative to the raw speed


def test_attractor_is_linear_near_goal_and_bounded_far(rng):
    ds = goal_attractor([0.2, -0.1, 0.3], gain=2.0, max_speed=0.5)
    near = jnp.asarray([0.2, -0.1, 0.3]) + 1e-4 * jnp.asarray(rng.normal(size=(50, 3)), jnp.float32)
    np.testing.assert_allclose(ds(near), -2.0 * (near - ds.goal), rtol=1e-5, atol=1e-9)
    far = jnp.asarray(rng.normal(size=(1000, 3)) * 100.0, jnp.float32)
    speed = np.linalg.norm(np.asarray(ds(far)), axis=-1)
    assert speed.max() <= 0.5 * (1 + SPEED_BOUND_SLACK) and speed.min() > 0.49
    np.testing.assert_array_equal(ds(ds.goal), np.zeros(3))


def test_saturation_gradient_finite_at_zero():
    g = jax.jacobian(lambda v: saturate_speed(v, 1.0))(jnp.zeros(3))
    np.testing.assert_allclose(g, np.eye(3), atol=1e-7)


def test_base_ds_alone_reaches_goal():
    # A field with no obstacle nearby: the policy equals its base DS.
    goal = jnp.array([0.5, 0.5, 0.0])
    policy = make_policy(sphere([10.0, 10.0, 10.0], 0.1), goal)
    starts = jnp.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.5], [0.5, 0.5, 0.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(policy(starts), policy.base(starts), atol=1e-7)
    result = rollout(policy, starts, steps=800, dt=0.01, goal_tolerance=1e-2)
    assert np.all(np.asarray(result.reached_step) >= 0)
    assert np.all(np.asarray(result.final_goal_error) <= 1e-2)


def test_invalid_attractor_arguments():
    with pytest.raises(ValueError, match="goal"):
        goal_attractor([0.0, 0.0])
    with pytest.raises(ValueError, match="gain"):
        goal_attractor([0.0, 0.0, 0.0], gain=0.0)


def _curved_demos(goal, n=6, T=120, dt=0.02, seed=0):
    """Demonstrations that bulge sideways on their way to the goal (unlike the attractor)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[:, None]
    demos = []
    for _ in range(n):
        start = np.array([-1.0, 0.0, 0.0]) + 0.2 * rng.normal(size=3)
        s = 3 * t**2 - 2 * t**3  # smooth time law, zero speed at both ends
        line = start + s * (goal - start)
        bulge = np.sin(np.pi * s) * np.array([0.0, 0.4, 0.2])
        demos.append(line + bulge)
    return demos, dt


def test_demonstration_pairs_shapes_and_errors():
    demos, dt = _curved_demos(np.zeros(3), n=2, T=10)
    x, v = demonstration_pairs(demos + [demos[0][:5]], dt)
    assert x.shape == v.shape == (25, 3)
    x2, _ = demonstration_pairs(np.stack(demos), dt)
    assert x2.shape == (20, 3)
    with pytest.raises(ValueError, match="shape"):
        demonstration_pairs([np.zeros((1, 3))], dt)
    with pytest.raises(ValueError, match="non-finite"):
        demonstration_pairs([np.full((4, 3), np.nan)], dt)
    with pytest.raises(ValueError, match="dt"):
        demonstration_pairs(demos, 0.0)


def test_learned_ds_fits_demos_and_converges_to_goal():
    goal = np.array([0.6, 0.1, -0.1])
    demos, dt = _curved_demos(goal)
    ds, info = fit_base_ds(demos, goal, dt=dt, steps=200, learning_rate=1e-2, hidden=(32, 32))
    assert info["loss_final"] < 0.3 * info["loss_initial"], info
    x, v = demonstration_pairs(demos, dt)
    attractor_error = float(np.mean(np.sum((np.asarray(ds.attractor(jnp.asarray(x, jnp.float32))) - v) ** 2, -1)))
    assert info["loss_final"] < 0.5 * attractor_error  # the correction explains what the attractor cannot
    # Convergence from anywhere, including far outside the demonstrations.
    policy = make_policy(sphere([10.0, 10.0, 10.0], 0.1), goal, base=ds)
    starts = jnp.asarray(np.random.default_rng(1).uniform(-2.0, 2.0, (32, 3)), jnp.float32)
    result = rollout(policy, starts, steps=500, dt=0.04, goal_tolerance=2e-2)
    assert np.all(np.asarray(result.reached_step) >= 0), np.asarray(result.final_goal_error).max()


def test_learned_ds_distance_to_goal_decreases_for_any_weights(x64, rng):
    """The projection's guarantee: (x - g)/|x - g| . x' <= -rho * attractor speed, whatever
    the network says (here: large random weights)."""
    ds = learned_base_ds([0.0, 0.0, 0.0], jax.random.PRNGKey(3), hidden=(16,))
    noisy = jax.tree.map(lambda p: 5.0 * jax.random.normal(jax.random.PRNGKey(4), p.shape, p.dtype), ds.params)
    ds = ds.replace(params=noisy)
    x = jnp.asarray(rng.normal(size=(5000, 3)))
    v, raw = jax.jit(lambda ds, x: (ds(x), ds.attractor(x) + ds.correction(x)))(ds, x)
    v, raw_speed = np.asarray(v), np.linalg.norm(np.asarray(raw), axis=-1)
    r = np.linalg.norm(np.asarray(x), axis=-1)
    radial = np.sum(np.asarray(x) * v, -1) / r
    bound = np.asarray(ds.min_approach * ds.attractor.speed_at_distance(jnp.asarray(r)))
    assert raw_speed.max() > 10.0  # the network really pushes against the goal somewhere
    assert np.all(radial <= -bound + GUARANTEE_ROUNDING * (1.0 + raw_speed))
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.jacobian(ds))(jnp.zeros(3)))))
