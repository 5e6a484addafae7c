"""Joint-space rollouts: tracking, limits, whole-arm avoidance, bad input, gradients, compiles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.arm import (
    ArmConfig,
    JointLimitError,
    arm_rollout,
    closest_reachable,
    limit_violations,
    load_arm,
    make_controller,
    tracking_summary,
)
from vger_jax.arm import rollout as rollout_module
from vger_jax.policy import PolicyConfig, box, make_policy, sphere

STEPS, DT = 300, 0.02  # shared by most tests so they share compiled programs
LINE_TOL = 2e-3  # m, largest distance of the end-effector path from the straight line
REACH_TOL = 0.02  # m, final end-effector position vs the closest reachable point
FD_RTOL = 1e-5  # finite differences vs reverse mode, float64
TRACKING_TOL = 0.01  # rad, servo position tracking error of the dynamics rollout

Q0 = np.array([1.2, 0.8, 0.6])  # planar arm start: end effector at (-0.15, 0.75, 0)
GOAL = np.array([0.55, -0.25, 0.0])
FAR = sphere([5.0, 5.0, 5.0], 0.1)  # no obstacle within reach: free space


def _controller(field, goal, dtype=jnp.float32, max_speed=0.5, **config):
    policy = make_policy(field, jnp.asarray(goal, dtype), config=PolicyConfig(gain=2.0, max_speed=max_speed))
    return make_controller(policy, ArmConfig(**config))


def test_straight_line_in_free_space():
    """In free space the policy is a radial attractor, so the task-space path is the
    straight segment to the goal; the pseudoinverse must track it."""
    arm = load_arm("planar3")
    result = arm_rollout(arm, _controller(FAR, GOAL, avoidance="ee"), Q0, steps=STEPS, dt=DT, clearance_field=FAR)
    ee = np.asarray(result.ee_path, np.float64)
    start = ee[0]
    direction = (GOAL - start) / np.linalg.norm(GOAL - start)
    offsets = (ee - start) - ((ee - start) @ direction)[:, None] * direction
    assert np.max(np.linalg.norm(offsets, axis=-1)) < LINE_TOL
    assert int(result.reached_step) > 0 and float(result.final_ee_error) < 0.01


def test_joint_limits_never_violated_over_random_batches():
    arm = load_arm("planar3")
    rng = np.random.default_rng(0)
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    q0 = rng.uniform(lower, upper, (48, 3))
    q0[:8] = np.where(rng.random((8, 3)) < 0.5, lower, upper)  # starts exactly at the limits
    obstacle = sphere([0.3, 0.3, 0.0], 0.08)
    for goal in ([1.5, 0.4, 0.2], [-0.2, -0.5, 0.0]):  # out of reach, and reachable
        result = arm_rollout(
            arm, _controller(obstacle, goal, max_speed=2.0), q0, steps=STEPS, dt=DT, record_spheres=False
        )
        counts = limit_violations(result.joints, arm.q_lower, arm.q_upper, result.joint_velocities, arm.velocity_limit)
        assert counts["position_violations"] == 0 and counts["velocity_violations"] == 0, counts
        assert np.all(np.isfinite(np.asarray(result.joints)))


def _obstacle_case(avoidance):
    arm = load_arm("planar3")
    obstacle = sphere([0.45, 0.3, 0.0], 0.05)  # beside the elbow's sweep, clear of the end effector's path
    return arm_rollout(
        arm, _controller(obstacle, GOAL, avoidance=avoidance), Q0, steps=STEPS, dt=DT, clearance_field=obstacle
    )


def test_whole_arm_avoidance_keeps_links_out_where_end_effector_control_hits():
    ee_only = _obstacle_case("ee")
    whole = _obstacle_case("whole_arm")
    assert float(ee_only.min_sphere_clearance.min()) < -0.01  # a link passes through the obstacle
    assert float(ee_only.min_ee_distance) > 0.1  # ... although the end effector stays well clear
    assert float(whole.min_sphere_clearance.min()) > 0.03
    assert int(whole.reached_step) > 0 and float(whole.final_ee_error) < 0.01


def test_goal_out_of_reach_stops_at_the_closest_reachable_point():
    arm = load_arm("planar3")
    goal = np.array([1.5, 0.3, 0.2])  # beyond the 0.9 m reach and off the arm's plane
    expected = 0.9 * np.array([1.5, 0.3, 0.0]) / np.linalg.norm([1.5, 0.3])
    point, distance = closest_reachable(arm, goal)
    np.testing.assert_allclose(point, expected, atol=0.01)
    result = arm_rollout(arm, _controller(FAR, goal), Q0, steps=STEPS, dt=DT, clearance_field=FAR)
    assert np.all(np.isfinite(np.asarray(result.joints)))
    np.testing.assert_allclose(result.ee_path[-1], expected, atol=REACH_TOL)
    assert float(result.final_ee_error) == pytest.approx(distance, abs=REACH_TOL)


def test_start_outside_joint_limits_is_a_clear_error():
    arm = load_arm("planar3")
    with pytest.raises(JointLimitError, match=r"joint2 = 2\.9000 not in \[-2\.6000, 2\.6000\]"):
        arm_rollout(arm, _controller(FAR, GOAL), [0.0, 2.9, 0.0], steps=STEPS, dt=DT)
    with pytest.raises(JointLimitError, match="shape"):
        arm_rollout(arm, _controller(FAR, GOAL), [0.0, 0.1], steps=STEPS, dt=DT)


def test_second_call_does_not_recompile():
    arm = load_arm("planar3")
    controller = _controller(FAR, GOAL)
    jax.block_until_ready(arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT, clearance_field=FAR))
    before = rollout_module._TRACE_COUNT[0]
    moved = load_arm("planar3", base_position=(0.1, 0.0, 0.2))  # a new Arm value, same model
    other = controller.with_goal(jnp.asarray([0.4, 0.4, 0.0], jnp.float32)).replace(damping=jnp.float32(0.1))
    jax.block_until_ready(
        arm_rollout(moved, other, Q0 - 0.2, steps=STEPS, dt=0.01, clearance_field=sphere([0.3, 0.3, 0.0], 0.1))
    )
    assert rollout_module._TRACE_COUNT[0] == before


def _gradient_problem():
    arm = load_arm("planar3")
    obstacle = sphere([0.2, 0.62, 0.0], 0.05)  # close to link 2, so the sphere terms are active
    controller = _controller(obstacle, [0.1, 0.45, 0.0], dtype=jnp.float64, max_speed=0.2)
    target = jnp.array([0.15, 0.5, 0.0])

    def loss(q0, goal, base, damping):
        ctl = controller.with_goal(goal).replace(damping=damping)
        result = arm_rollout(arm.with_base(base), ctl, q0, steps=25, dt=0.02, record_spheres=False)
        return jnp.sum((result.ee_path[-1] - target) ** 2) + 0.1 * jnp.sum(result.min_sphere_distance)

    args = (
        jnp.asarray([0.3, 1.2, 0.9]),
        jnp.asarray([0.1, 0.45, 0.0]),
        jnp.asarray([0.0, 0.02, 0.0]),
        jnp.asarray(0.05),
    )
    return loss, args


def _central_difference(value, args, i, direction, eps=1e-6):
    up, down = list(args), list(args)
    up[i] = args[i] + eps * direction
    down[i] = args[i] - eps * direction
    return (float(value(*up)) - float(value(*down))) / (2 * eps)


def test_directional_derivatives_match_finite_differences(x64):
    """Forward mode through the scan (kinematics, field, gated whole-arm solve, limits)
    against central differences, along random directions in the start, the goal, the base
    position and the damping. One compiled jvp serves every direction and the primal values."""
    loss, args = _gradient_problem()
    jvp = jax.jit(lambda primals, tangents: jax.jvp(loss, primals, tangents))
    zeros = tuple(jnp.zeros_like(a) for a in args)
    value = lambda *a: jvp(tuple(a), zeros)[0]
    rng = np.random.default_rng(0)
    for i, arg in enumerate(args):
        direction = jnp.asarray(rng.normal(size=np.shape(arg)))
        tangents = tuple(direction if j == i else zeros[j] for j in range(len(args)))
        derivative = float(jvp(args, tangents)[1])
        assert np.isfinite(derivative)
        assert derivative == pytest.approx(_central_difference(value, args, i, direction), rel=FD_RTOL, abs=1e-9)


@pytest.mark.slow
def test_reverse_mode_gradients_match_finite_differences(x64):
    """jax.grad w.r.t. every argument, each coordinate against central differences."""
    loss, args = _gradient_problem()
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3)))
    value = lambda *a: value_and_grad(*a)[0]
    _, grads = value_and_grad(*args)
    for i, (arg, grad) in enumerate(zip(args, grads)):
        assert np.all(np.isfinite(np.asarray(grad)))
        flat_grad = np.asarray(grad).reshape(-1)
        for k in range(flat_grad.size):
            unit = jnp.zeros(np.size(arg)).at[k].set(1.0).reshape(np.shape(arg))
            assert flat_grad[k] == pytest.approx(_central_difference(value, args, i, unit), rel=FD_RTOL, abs=1e-8)


def test_mjx_dynamics_tracks_the_commanded_velocities():
    arm = load_arm("planar3")
    result = arm_rollout(arm, _controller(FAR, GOAL), Q0, steps=STEPS, dt=DT, dynamics=True)
    summary = tracking_summary(result.tracking_error, result.velocity_tracking_error)
    assert summary["position_max_rad"] < TRACKING_TOL
    assert float(result.final_ee_error) < 0.01
    counts = limit_violations(result.joints, arm.q_lower, arm.q_upper)
    assert counts["position_violations"] == 0
    with pytest.raises(ValueError, match="multiple of the model timestep"):
        arm_rollout(arm, _controller(FAR, GOAL), Q0, steps=STEPS, dt=0.0115, dynamics=True)


@pytest.mark.slow
def test_panda_whole_arm_avoidance_around_a_post():
    """A thin post beside the Panda's forearm: end-effector-only control drives the forearm
    into it; whole-arm control keeps every sphere clear and still reaches the goal."""
    arm = load_arm("panda")
    post = box([0.35, 0.25, 0.5], [0.03, 0.03, 0.3])
    q0 = np.asarray(arm.home)
    out = {}
    for mode in ("ee", "whole_arm"):
        controller = _controller(post, [0.3, 0.45, 0.35], avoidance=mode)
        out[mode] = arm_rollout(arm, controller, q0, steps=STEPS, dt=DT, clearance_field=post)
    assert float(out["ee"].min_sphere_clearance.min()) < -0.01
    assert float(out["whole_arm"].min_sphere_clearance.min()) > 0.02
    assert float(out["whole_arm"].final_ee_error) < 0.01
