"""The "chain" kinematics against C MuJoCo, against the MJX path, and on joints the shipped
arms do not have (slide, off-centre hinges, a reference angle, two joints on one body, a
branch); models it cannot reproduce raise, or make ``load_arm`` fall back to "mjx". The arm's
``kinematics`` field: the default, switching, validation, and the controller and rollout with
either method."""

# pyright: reportAttributeAccessIssue=false
# (mujoco's compiled bindings ship no stubs)

import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from _mujoco_reference import BASE_POSITION, BASE_QUAT, c_mujoco_sites, shipped_reference
from vger_jax.arm import (
    KINEMATICS_METHODS,
    MODELS,
    ArmConfig,
    ArmModelError,
    arm_rollout,
    forward_kinematics,
    joint_velocity,
    load_arm,
    make_controller,
)
from vger_jax.arm import rollout as rollout_module
from vger_jax.arm.kinematics import ChainKinematicsError, _chain_site_kinematics, chain_tables
from vger_jax.arm.model import MODELS_DIR
from vger_jax.policy import PolicyConfig, make_policy, sphere

CHAIN_TOL_F64 = 1e-10  # m and m/rad: the chain in float64 vs C MuJoCo (float64)
CHAIN_TOL_F32 = 1e-5  # the chain in float32 vs C MuJoCo (float64)
STEP_TOL_F64 = 1e-8  # rad/s, m/s, m: the control step with either method, float64
ROLLOUT_TOL_F64 = 1e-8  # rad, rad/s, m: a short rollout with either method, float64


_chain = jax.jit(lambda arm, q: forward_kinematics(arm, q, method="chain"))
_mjx = jax.jit(lambda arm, q: forward_kinematics(arm, q, method="mjx"))


def _configurations(lower, upper, n, seed=0):
    return np.random.default_rng(seed).uniform(lower, upper, (n, len(lower)))


def _stacked(kin):
    points = np.concatenate([kin.sphere_positions, kin.ee_position[:, None]], 1)
    jacobians = np.concatenate([kin.sphere_jacobians, kin.ee_jacobian[:, None]], 1)
    return points, jacobians


def _check_chain_against_c_mujoco(name, dtype, atol, seed):
    arm = load_arm(name, base_position=BASE_POSITION, base_quat=BASE_QUAT)
    qs = _configurations(np.asarray(arm.q_lower), np.asarray(arm.q_upper), 8, seed=seed)
    kin = _chain(arm, jnp.asarray(qs, dtype))
    assert kin.ee_jacobian.dtype == dtype
    points, jacobians = _stacked(kin)
    for b, q in enumerate(qs):
        ref_x, ref_j = shipped_reference(name, q)
        np.testing.assert_allclose(points[b], ref_x, rtol=0, atol=atol)
        np.testing.assert_allclose(jacobians[b], ref_j, rtol=0, atol=atol)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_chain_matches_c_mujoco_in_float64(name, x64):
    _check_chain_against_c_mujoco(name, jnp.float64, CHAIN_TOL_F64, seed=1)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_chain_matches_c_mujoco_in_float32(name):
    _check_chain_against_c_mujoco(name, jnp.float32, CHAIN_TOL_F32, seed=2)


# Slide joints, a hinge off its body's origin about a slanted axis, a reference angle (qpos0),
# two joints on one body, a joint-less body between moving ones, and two branches.
TREE = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" quat="0.9 0.1 0.3 -0.2">
      <geom type="sphere" size="0.05" mass="1"/>
      <body name="a" pos="0.2 0 0.1" quat="0.7 0.7 0 0">
        <joint type="hinge" axis="0.3 -0.5 0.8" pos="0.05 0.02 -0.03" ref="0.4"/>
        <joint type="slide" axis="1 1 0" ref="0.1"/>
        <geom type="sphere" size="0.05" mass="1"/>
        <site name="s_a" pos="0.1 0.2 -0.1"/>
        <body name="fixed" pos="0 0.3 0" quat="0.5 0.5 -0.5 0.5">
          <geom type="sphere" size="0.05" mass="1"/>
          <body name="b" pos="0.1 0 0.2">
            <joint type="hinge" axis="0 1 0"/>
            <geom type="sphere" size="0.05" mass="1"/>
            <site name="s_b" pos="0.3 -0.1 0.05"/>
          </body>
        </body>
        <body name="c" pos="-0.2 0.1 0" quat="0.8 0 0.6 0">
          <joint type="slide" axis="0 0 1" pos="0.1 0 0"/>
          <joint type="hinge" axis="1 0 0" pos="0 0.1 0.1"/>
          <geom type="sphere" size="0.05" mass="1"/>
          <site name="s_c" pos="0.05 0.05 0.3"/>
        </body>
      </body>
    </body>
    <site name="s_world" pos="1 2 3"/>
  </worldbody>
</mujoco>
"""


def test_chain_handles_slides_offsets_references_and_branches(x64):
    m = mujoco.MjModel.from_xml_string(TREE)
    assert m.nq == m.nv == 5 and np.any(m.qpos0 != 0)
    tables = chain_tables(m)
    sites = np.arange(m.nsite)
    step = jax.jit(jax.vmap(lambda q: _chain_site_kinematics(tables, sites, q)))
    qs = _configurations(-np.full(m.nq, 2.0), np.full(m.nq, 2.0), 6, seed=3)
    points, jacobians = step(jnp.asarray(qs))
    for b, q in enumerate(qs):
        ref_x, ref_j = c_mujoco_sites(m, q, sites)
        np.testing.assert_allclose(points[b], ref_x, rtol=0, atol=CHAIN_TOL_F64)
        np.testing.assert_allclose(jacobians[b], ref_j, rtol=0, atol=CHAIN_TOL_F64)
    # The Jacobians are those of the positions (forward mode through the chain).
    auto = jax.jacfwd(lambda q: _chain_site_kinematics(tables, sites, q)[0])(jnp.asarray(qs[0]))
    np.testing.assert_allclose(jacobians[0], auto, rtol=0, atol=CHAIN_TOL_F64)


@pytest.mark.parametrize(
    "joint, words", [('<joint type="ball"/>', "ball joint"), ('<freejoint name="free"/>', "free joint")]
)
def test_chain_refuses_joints_it_cannot_reproduce(joint, words):
    m = mujoco.MjModel.from_xml_string(
        f'<mujoco><worldbody><body>{joint}<geom type="sphere" size="0.1" mass="1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ChainKinematicsError, match=words) as err:
        chain_tables(m)
    assert 'kinematics="mjx"' in str(err.value)


def test_chain_refuses_mocap_bodies():
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body mocap="true"><geom type="sphere" size="0.1"/></body>'
        '<body><joint/><geom type="sphere" size="0.1" mass="1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ChainKinematicsError, match="mocap"):
        chain_tables(m)


def _mocap_planar3(tmp_path):
    """planar3 with a mocap body beside it: it follows the arm conventions, the chain cannot
    reproduce it."""
    text = (MODELS_DIR / "planar3.xml").read_text()
    text = text.replace(
        "  <worldbody>\n",
        '  <worldbody>\n    <body name="target" mocap="true" pos="1 1 0"><geom type="sphere" size="0.02"/></body>\n',
        1,
    )
    path = tmp_path / "planar3_mocap.xml"
    path.write_text(text)
    return path


def test_load_arm_defaults_to_chain_and_with_kinematics_switches():
    arm = load_arm("planar3")
    assert arm.kinematics == "chain" == KINEMATICS_METHODS[0]
    q = jnp.zeros((2, 3), jnp.float32)
    assert "dot_general" not in str(jax.make_jaxpr(lambda q: forward_kinematics(arm, q))(q))  # the chain
    mjx = arm.with_kinematics("mjx")
    assert mjx.kinematics == "mjx" and arm.kinematics == "chain"  # a new arm; the old one unchanged
    assert "dot_general" in str(jax.make_jaxpr(lambda q: forward_kinematics(mjx, q))(q))  # MJX's
    assert load_arm("planar3", kinematics="mjx").kinematics == "mjx"
    assert mjx.with_kinematics("chain").kinematics == "chain"
    # Static: in the pytree structure (so in every compile cache key), not a leaf.
    assert jax.tree.structure(arm) != jax.tree.structure(mjx)
    assert len(jax.tree.leaves(arm)) == len(jax.tree.leaves(mjx))
    assert arm.with_base([0.1, 0.2, 0.3]).kinematics == "chain" and mjx.with_base([0.1, 0.2, 0.3]).kinematics == "mjx"
    # method= overrides the arm's for one call
    assert "dot_general" in str(jax.make_jaxpr(lambda q: forward_kinematics(arm, q, method="mjx"))(q))


def test_an_unknown_kinematics_method_names_the_valid_ones():
    arm = load_arm("planar3")
    q = jnp.zeros(3, jnp.float32)
    message = "kinematics must be one of 'chain', 'mjx', got 'dh'"
    with pytest.raises(ArmModelError, match=message):
        load_arm("planar3", kinematics="dh")
    with pytest.raises(ArmModelError, match=message):
        arm.with_kinematics("dh")
    with pytest.raises(ArmModelError, match=message):
        forward_kinematics(arm, q, method="dh")
    with pytest.raises(ArmModelError, match=message):
        arm.replace(kinematics="dh")
    assert issubclass(ArmModelError, ValueError)


def test_a_model_the_chain_cannot_reproduce_falls_back_to_mjx(tmp_path):
    path = _mocap_planar3(tmp_path)
    with pytest.warns(RuntimeWarning, match='"mjx" instead of the default "chain".*mocap'):
        arm = load_arm(path)
    assert arm.kinematics == "mjx"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per model
        assert load_arm(path).kinematics == "mjx"
        assert load_arm(path, kinematics="mjx").kinematics == "mjx"
    with pytest.raises(ChainKinematicsError, match="mocap"):
        load_arm(path, kinematics="chain")
    with pytest.raises(ChainKinematicsError, match="mocap"):
        arm.with_kinematics("chain")
    # MJX's kinematics of it are the arm's without the mocap body.
    q = jnp.asarray([0.3, -0.4, 0.5], jnp.float32)
    np.testing.assert_allclose(
        forward_kinematics(arm, q).ee_position, forward_kinematics(load_arm("planar3"), q).ee_position, atol=1e-6
    )


def _planar_controller(arm, dtype=None):
    obstacle = sphere(arm.to_world(jnp.array([0.35, 0.45, 0.0])), 0.08)
    goal = jnp.asarray(arm.to_world(jnp.array([0.55, -0.25, 0.0])), dtype)
    policy = make_policy(obstacle, goal, config=PolicyConfig(gain=2.0, max_speed=0.5))
    return make_controller(policy, ArmConfig(avoidance="whole_arm"))


def test_chain_matches_mjx_in_the_control_step(x64):
    """The whole-arm control step of the planar arm near an obstacle with each method as the
    arm's kinematics, float64: the same step to rounding. (In float32 both methods differ from
    float64 by up to ~1e-2 rad/s in qdot at ill-conditioned Panda configurations, the weighted
    solve amplifying rounding, the chain no more than MJX; a whole Panda rollout with each
    method: experiments/arm_compile_anatomy.py. The Panda's kinematics match C MuJoCo to 1e-10
    above, as MJX's do.)"""
    arm = load_arm("planar3", base_position=BASE_POSITION, base_quat=BASE_QUAT)
    controller = _planar_controller(arm)
    q = jnp.asarray(_configurations(np.asarray(arm.q_lower), np.asarray(arm.q_upper), 16, seed=4))
    step = jax.jit(lambda a, c, q: jax.vmap(lambda x: joint_velocity(a, c, x, jnp.asarray(0.02)))(q))
    results = {method: step(arm.with_kinematics(method), controller, q) for method in ("mjx", "chain")}
    a, b = results["mjx"], results["chain"]
    assert b.qdot.dtype == jnp.float64
    for got, want in zip(_stacked(b.kinematics), _stacked(a.kinematics)):
        np.testing.assert_allclose(got, want, rtol=0, atol=CHAIN_TOL_F64)
    for field in ("qdot", "qdot_unlimited", "ee_velocity", "ee_distance", "sphere_distance"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=0, atol=STEP_TOL_F64, err_msg=field)


def test_rollout_with_chain_and_mjx_agree(x64):
    """A short whole-arm rollout of the planar arm near an obstacle, float64, with the arm's
    kinematics "chain" and "mjx": one compile each (the method is static, in the cache key),
    the same paths to rounding."""
    arm = load_arm("planar3", base_position=BASE_POSITION, base_quat=BASE_QUAT)
    controller = _planar_controller(arm, jnp.float64)
    q0 = _configurations(np.asarray(arm.q_lower) * 0.8, np.asarray(arm.q_upper) * 0.8, 4, seed=5)
    results = {}
    for method in ("chain", "mjx"):
        traces = rollout_module._TRACE_COUNT[0]
        results[method] = arm_rollout(arm.with_kinematics(method), controller, q0, steps=8, dt=0.02)
        assert rollout_module._TRACE_COUNT[0] == traces + 1, method  # its own program, not the other's
    a, b = results["mjx"], results["chain"]
    assert b.joints.dtype == jnp.float64
    for field in ("joints", "joint_velocities", "ee_path", "ee_velocity", "sphere_paths", "min_sphere_distance"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=0, atol=ROLLOUT_TOL_F64, err_msg=field)
    np.testing.assert_array_equal(b.reached_step, a.reached_step)
