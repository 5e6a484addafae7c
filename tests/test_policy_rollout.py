"""Rollouts: obstacle avoidance around a sphere, holding still after the goal, validation
before tracing, problem reports, no recompilation, vmap over goals and gains, remat."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.policy import (
    PolicyConfig,
    check_problem,
    integrate_step,
    make_policy,
    make_step_function,
    rollout,
    sphere,
)

# The package re-exports the function ``rollout``, which shadows the submodule's attribute.
rollout_module = importlib.import_module("vger_jax.policy.rollout")

RADIUS = 0.3
GOAL = (1.0, 0.0, 0.0)
CONFIG = PolicyConfig(gain=2.0, max_speed=1.0)
RK4_VS_EXACT_ATOL = 1e-5  # float32 RK4, dt = 0.05, linear attractor vs its exponential solution
REMAT_ATOL = 1e-6  # float32: chunked + checkpointed scan vs plain scan (same arithmetic)
REMAT_GRAD_RTOL = 1e-4  # float32 gradients through 300 steps: recomputation fuses differently


def _policy():
    return make_policy(sphere([0.0, 0.0, 0.0], RADIUS), GOAL, config=CONFIG)


def _grid_starts():
    """A 6 x 6 grid on the plane x = -1 behind the sphere, avoiding the line through the
    sphere's centre and the goal (on it the flow has a saddle at the sphere, where the
    tangential velocity is exactly zero)."""
    offsets = np.array([-0.5, -0.3, -0.1, 0.1, 0.3, 0.5])
    return np.array([[-1.0, y, z] for y in offsets for z in offsets], np.float32)


def test_every_grid_start_reaches_goal_without_entering_sphere():
    policy = _policy()
    starts = _grid_starts()
    result = rollout(policy, starts, steps=500, dt=0.01, goal_tolerance=2e-2)
    traj = np.asarray(result.trajectories)
    assert traj.shape == (36, 501, 3)
    signed = np.linalg.norm(traj, axis=-1) - RADIUS
    assert signed.min() > 0.0, signed.min()
    np.testing.assert_array_less(-1, np.asarray(result.reached_step))
    np.testing.assert_allclose(result.min_distance, signed.min(1), atol=1e-6)
    # The straight lines from these starts would pass through the sphere (the test has teeth).
    t = np.linspace(0.0, 1.0, 200)[:, None, None]
    lines = starts[None] + t * (np.asarray(GOAL) - starts[None])
    assert (np.linalg.norm(lines, axis=-1).min(0) < RADIUS).sum() >= 4
    # Bookkeeping agrees with the trajectories.
    seg = np.linalg.norm(np.diff(traj, axis=1), axis=-1).sum(1)
    np.testing.assert_allclose(result.path_length, seg, rtol=1e-5)
    np.testing.assert_allclose(
        result.final_goal_error, np.linalg.norm(traj[:, -1] - np.asarray(GOAL), axis=-1), atol=1e-6
    )
    np.testing.assert_allclose(result.start_distance, signed[:, 0], atol=1e-6)
    assert float(result.goal_distance) == pytest.approx(1.0 - RADIUS)


def test_trajectory_holds_still_after_reaching_goal():
    policy = _policy()
    result = rollout(policy, jnp.array([[0.5, 0.4, 0.0], [0.9, 0.0, 0.0]]), steps=300, dt=0.01, goal_tolerance=5e-2)
    traj = np.asarray(result.trajectories)
    for b, step in enumerate(np.asarray(result.reached_step)):
        assert step >= 0
        assert np.linalg.norm(traj[b, step] - np.asarray(GOAL)) <= 5e-2
        if step > 0:
            assert np.linalg.norm(traj[b, step - 1] - np.asarray(GOAL)) > 5e-2
        np.testing.assert_array_equal(traj[b, step:], np.broadcast_to(traj[b, step], traj[b, step:].shape))
    # Zero-length problem: start at the goal holds still from step 0, path length 0.
    at_goal = rollout(policy, jnp.asarray(GOAL), steps=10, dt=0.01)
    assert int(at_goal.reached_step) == 0 and float(at_goal.path_length) == 0.0
    grad = jax.grad(lambda s: jnp.sum(rollout(policy, s, steps=10, dt=0.01).trajectories))(jnp.asarray(GOAL))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_single_start_has_no_batch_axis():
    result = rollout(_policy(), jnp.array([-1.0, 0.2, 0.1]), steps=5, dt=0.01)
    assert result.trajectories.shape == (6, 3)
    assert result.reached_step.shape == result.path_length.shape == result.min_distance.shape == ()


def test_rk4_matches_exact_solution_of_linear_attractor():
    # Far from the obstacle and at low speed the policy is x' = -K (x - g) (saturation ~ off).
    policy = make_policy(sphere([10.0, 10.0, 10.0], 0.1), GOAL, config=PolicyConfig(gain=1.0, max_speed=1e3))
    x0 = jnp.array([0.0, 0.5, -0.5])
    steps, dt = 40, 0.05
    exact = np.asarray(GOAL) + (np.asarray(x0) - np.asarray(GOAL)) * np.exp(-1.0 * steps * dt)
    rk4 = rollout(policy, x0, steps=steps, dt=dt, integrator="rk4", goal_tolerance=0.0).trajectories[-1]
    euler = rollout(policy, x0, steps=steps, dt=dt, integrator="euler", goal_tolerance=0.0).trajectories[-1]
    rk4_step = make_step_function(policy, dt=dt, integrator="rk4")
    y = x0
    for _ in range(steps):
        y = rk4_step(y)[0]
    np.testing.assert_allclose(y, rk4, atol=1e-6)
    assert np.abs(np.asarray(rk4) - exact).max() < RK4_VS_EXACT_ATOL
    assert np.abs(np.asarray(euler) - exact).max() > 100 * RK4_VS_EXACT_ATOL  # first order


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start=np.zeros((2, 2))), "start must have shape"),
        (dict(start=np.zeros((3, 3, 3))), "start must have shape"),
        (dict(start=np.zeros((0, 3))), "start must have shape"),
        (dict(start=np.array([np.nan, 0.0, 0.0])), "start must be finite"),
        (dict(start=np.array([np.inf, 0.0, 0.0])), "start must be finite"),
        (dict(dt=0.0), "dt must be"),
        (dict(dt=-0.1), "dt must be"),
        (dict(dt=np.nan), "dt must be"),
        (dict(dt=np.ones(2)), "dt must be a scalar"),
        (dict(steps=0), "steps must be"),
        (dict(steps=-5), "steps must be"),
        (dict(steps=2.5), "steps must be"),
        (dict(goal_tolerance=-1.0), "goal_tolerance"),
        (dict(integrator="midpoint"), "integrator"),
        (dict(remat_chunk=0), "remat_chunk"),
    ],
)
def test_bad_arguments_raise_before_tracing(kwargs, match):
    args = dict(start=np.zeros(3) - 1.0, steps=10, dt=0.01)
    args.update(kwargs)
    before = rollout_module._TRACE_COUNT[0]
    with pytest.raises(ValueError, match=match):
        rollout(_policy(), args.pop("start"), **args)
    assert rollout_module._TRACE_COUNT[0] == before


def test_non_finite_goal_rejected():
    policy = _policy()
    with pytest.raises(ValueError, match="goal"):
        rollout(policy.with_goal(jnp.array([np.nan, 0.0, 0.0])), jnp.zeros(3), steps=5, dt=0.1)
    with pytest.raises(ValueError, match="goal"):
        rollout(policy.with_goal(jnp.zeros(2)), jnp.zeros(3), steps=5, dt=0.1)


def test_starts_inside_on_surface_and_goal_inside_are_reported_and_finite():
    policy = make_policy(sphere([0.0, 0.0, 0.0], RADIUS), [0.05, 0.0, 0.0], config=CONFIG)  # goal inside
    starts = jnp.array([[0.0, 0.1, 0.0], [-RADIUS, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 0.2, 0.1], [0.05, 0.0, 0.0]])
    warnings = check_problem(policy, starts, goal_tolerance=1e-2)
    text = "\n".join(warnings)
    assert "inside an obstacle" in text and "indices 0, 2" in text
    assert "within 0.001 of a surface" in text and "indices 1" in text
    assert (
        "goal" in text
        and "inside an obstacle" in warnings[[i for i, w in enumerate(warnings) if w.startswith("goal")][0]]
    )
    assert "already within the goal tolerance" in text
    assert "gradient is zero" in text  # the centre of the sphere
    result = rollout(policy, starts, steps=200, dt=0.01, goal_tolerance=1e-2)
    for leaf in jax.tree.leaves(result):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.all(np.asarray(result.start_distance)[:3] <= 0.0) and float(result.goal_distance) < 0.0
    # The outside start stops at the surface instead of reaching the enclosed goal.
    assert int(result.reached_step[3]) == -1 and float(result.min_distance[3]) > 0.0
    assert check_problem(_policy(), _grid_starts()) == []


def test_second_call_with_new_values_does_not_recompile():
    policy = _policy()
    starts = jnp.asarray(_grid_starts()[:8])
    jax.block_until_ready(rollout(policy, starts, steps=20, dt=0.01, goal_tolerance=1e-2))
    before = rollout_module._TRACE_COUNT[0]
    cache_before = rollout_module._rollout_jit._cache_size()
    other = make_policy(
        sphere([0.1, 0.2, 0.0], 0.25), [0.9, -0.1, 0.2], config=PolicyConfig(k=5.0, beta=50.0, gain=1.5)
    )
    jax.block_until_ready(rollout(other, starts + 0.01, steps=20, dt=0.02, goal_tolerance=3e-2))
    jax.block_until_ready(rollout(policy, np.asarray(starts) * 0.9, steps=20, dt=0.005, goal_tolerance=0.0))
    assert rollout_module._TRACE_COUNT[0] == before
    assert rollout_module._rollout_jit._cache_size() == cache_before


def test_vmap_over_goals_and_gains_matches_separate_calls():
    policy = _policy()
    starts = jnp.asarray(_grid_starts()[:4])
    goals = jnp.array([[1.0, 0.0, 0.0], [0.8, 0.4, 0.0], [1.0, -0.3, 0.3]])
    batched = jax.vmap(lambda g: rollout(policy.with_goal(g), starts, steps=50, dt=0.02).trajectories)(goals)
    assert batched.shape == (3, 4, 51, 3)
    for i, g in enumerate(goals):
        single = rollout(policy.with_goal(g), starts, steps=50, dt=0.02).trajectories
        np.testing.assert_allclose(batched[i], single, atol=1e-6)
    ks = jnp.array([1.0, 20.0, 400.0])
    by_k = jax.jit(jax.vmap(lambda k: rollout(policy.replace(k=k), starts, steps=50, dt=0.02).min_distance))(ks)
    for i, k in enumerate(ks):
        np.testing.assert_allclose(
            by_k[i], rollout(policy.replace(k=k), starts, steps=50, dt=0.02).min_distance, atol=1e-6
        )
    assert np.all(np.asarray(by_k[2]) >= np.asarray(by_k[0]) - 1e-6)  # a stronger metric keeps farther away


def test_remat_gives_same_values_and_gradients_with_bounded_memory():
    """Reverse mode through 300 steps: chunks of 32 under jax.checkpoint (9 chunks and a
    remainder of 12) give the plain scan's values and gradients, and the compiled program's
    temporary memory shrinks (a plain scan keeps every step's intermediates)."""
    policy = _policy()
    starts = jnp.asarray(_grid_starts()[:16])

    def compiled(chunk):
        def loss(s):
            r = rollout(policy, s, steps=300, dt=0.01, remat_chunk=chunk)
            return jnp.sum(r.trajectories[:, -1] ** 2) + jnp.sum(r.path_length), r

        return jax.jit(jax.value_and_grad(loss, has_aux=True)).lower(starts).compile()

    plain, chunked = compiled(None), compiled(32)
    (_, r0), g0 = plain(starts)
    (_, r1), g1 = chunked(starts)
    np.testing.assert_allclose(r1.trajectories, r0.trajectories, atol=REMAT_ATOL)
    np.testing.assert_allclose(g1, g0, rtol=REMAT_GRAD_RTOL, atol=REMAT_ATOL)
    np.testing.assert_array_equal(r1.reached_step, r0.reached_step)
    plain_bytes = plain.memory_analysis().temp_size_in_bytes
    chunked_bytes = chunked.memory_analysis().temp_size_in_bytes
    assert chunked_bytes < plain_bytes / 3, (plain_bytes, chunked_bytes)


def test_step_function_matches_rollout_steps():
    policy = _policy()
    x = jnp.array([-1.0, 0.2, 0.1])
    step = make_step_function(policy, dt=0.01)
    traj = rollout(policy, x, steps=5, dt=0.01).trajectories  # compiled by test_single_start_has_no_batch_axis
    y = x
    for t in range(5):
        y, f = step(y)
        np.testing.assert_allclose(y, traj[t + 1], atol=1e-6)
    np.testing.assert_allclose(
        integrate_step(policy, x, 0.01, "rk4")[0], integrate_step(policy, x, 0.01, "euler")[0], atol=1e-3
    )
    with pytest.raises(ValueError, match="dt"):
        make_step_function(policy, dt=0.0)
    with pytest.raises(ValueError, match="integrator"):
        make_step_function(policy, dt=0.1, integrator="leapfrog")


def test_progress_fn_reports_from_inside_the_scan_without_recompiling_per_hook():
    policy = _policy()
    starts = jnp.asarray(_grid_starts()[:4])
    plain = rollout(policy, starts, steps=30, dt=0.01, goal_tolerance=1e-2)
    first, second = [], []
    with_progress = rollout(
        policy,
        starts,
        steps=30,
        dt=0.01,
        goal_tolerance=1e-2,
        progress_every=10,
        progress_fn=lambda done, total: first.append((done, total)),
    )
    cache = rollout_module._rollout_jit._cache_size()
    traces = rollout_module._TRACE_COUNT[0]
    rollout(
        policy,
        starts * 0.9,
        steps=30,
        dt=0.01,
        goal_tolerance=1e-2,
        progress_every=10,
        progress_fn=lambda done, total: second.append(done),
    )
    assert rollout_module._rollout_jit._cache_size() == cache and rollout_module._TRACE_COUNT[0] == traces
    # One report per chunk of 10 steps, not one per start (the chunk counter is not batched).
    assert sorted(first) == [(10, 30), (20, 30), (30, 30)] and sorted(second) == [10, 20, 30]
    np.testing.assert_array_equal(np.asarray(with_progress.trajectories), np.asarray(plain.trajectories))
    assert len(importlib.import_module("vger_jax.progress").HOOKS) == 0  # released once the result is ready
    # remat chunks report once each
    remat = []
    rollout(policy, starts, steps=30, dt=0.01, remat_chunk=15, progress_fn=lambda d, t: remat.append(d))
    assert sorted(remat) == [15, 30]
