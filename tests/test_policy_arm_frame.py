"""The arm follows the task-space policy in the policy's frame (``PolicyConfig.frame``).

``make_policy`` applies k, beta, eps to f / frame_scale when the field stores a normalisation;
the arm controller must do the same, at the end effector (where its commanded velocity is the
policy's velocity, goal relaxation and the metric's sides included) and at every link sphere (the whole-arm metric).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.arm import ArmConfig, forward_kinematics, joint_velocity, load_arm, make_controller
from vger_jax.policy import PolicyConfig, make_policy
from vger_jax.policy import fields as F

MATCH_TOL = 1e-10  # float64: the same expression evaluated two ways

SCALE = 0.25  # world metres per normalised unit: the field-frame metric differs a lot from the world one
CENTER = np.array([0.1, -0.2, 0.0])


def _setup(q, near="elbow"):
    """A planar arm at q with a sphere obstacle (radius 5 cm) 1 cm from its elbow sphere, or
    3 cm from its end effector (there w = 1/2 in the field frame, ~1 in world units), seen
    through a framed field."""
    arm = load_arm("planar3", dtype=jnp.float64)
    kin = forward_kinematics(arm, jnp.asarray(q, jnp.float64))
    if near == "elbow":
        centre_w = np.asarray(kin.sphere_positions[2], np.float64)
        centre_w = centre_w + np.array([0.0, float(arm.sphere_radius[2]) + 0.01 + 0.05, 0.0])
    else:
        centre_w = np.asarray(kin.ee_position, np.float64) + np.array([0.0, 0.03 + 0.05, 0.0])
    field = F.framed_field(F.sphere((centre_w - CENTER) / SCALE, 0.05 / SCALE), CENTER, SCALE)
    ee = np.asarray(kin.ee_position, np.float64)
    goal = ee + np.array([0.05, 0.12, 0.0])  # the end effector moves towards the obstacle's side
    return arm, field, goal, ee


@pytest.mark.parametrize("sides", ["both", "approach"])
def test_end_effector_velocity_is_the_policys_in_the_field_frame(x64, sides):
    q = np.array([0.4, 0.9, 0.7])
    arm, field, goal, ee = _setup(q, near="ee")
    policy = make_policy(field, jnp.asarray(goal), config=PolicyConfig(gain=2.0, max_speed=0.5))
    assert float(policy.frame_scale) == SCALE
    # A goal relaxation radius reaching the end effector, and the metric's sides (a guided
    # policy's approach-only metric): the controller must apply both too.
    policy = policy.replace(relax_radius=jnp.asarray(0.2), sides=sides)
    step = jax.jit(joint_velocity)(arm, make_controller(policy, ArmConfig(avoidance="ee")), jnp.asarray(q), 0.01)
    expected = np.asarray(policy(jnp.asarray(ee)))
    assert 0.1 < float(policy.weight(jnp.asarray(ee), field(jnp.asarray(ee)))) < 0.9  # the metric (relaxed) acts here
    np.testing.assert_allclose(np.asarray(step.ee_velocity), expected, rtol=0, atol=MATCH_TOL)


def test_whole_arm_metric_in_the_field_frame_equals_world_constants_rescaled(x64):
    """w(f / s; k, beta, eps) = w(f; k s^4, beta / s, eps s): the field-frame controller and a
    world-frame one with the rescaled constants command the same joint velocities."""
    q = np.array([0.4, 0.9, 0.7])
    arm, field, goal, _ = _setup(q)
    k, beta, eps = 20.0, 100.0, 1e-8
    framed = make_policy(field, jnp.asarray(goal), config=PolicyConfig(k=k, beta=beta, eps=eps, gain=2.0))
    world = make_policy(
        field,
        jnp.asarray(goal),
        config=PolicyConfig(k=k * SCALE**4, beta=beta / SCALE, eps=eps * SCALE, gain=2.0, frame="world"),
        base=framed.base,
    )
    step = jax.jit(joint_velocity)
    config = ArmConfig(avoidance="whole_arm")
    a = step(arm, make_controller(framed, config), jnp.asarray(q), 0.01)
    b = step(arm, make_controller(world, config), jnp.asarray(q), 0.01)
    # The sphere term is active (the test would not see a wrong frame otherwise) ...
    assert float(a.sphere_distance[2]) < 0.05
    ee_only = step(arm, make_controller(framed, ArmConfig(avoidance="ee")), jnp.asarray(q), 0.01)
    assert np.linalg.norm(np.asarray(a.qdot_unlimited - ee_only.qdot_unlimited)) > 1e-3
    # ... and the two frames agree.
    np.testing.assert_allclose(np.asarray(a.qdot_unlimited), np.asarray(b.qdot_unlimited), rtol=1e-9, atol=MATCH_TOL)
    np.testing.assert_allclose(np.asarray(a.ee_velocity), np.asarray(b.ee_velocity), rtol=1e-9, atol=MATCH_TOL)
