"""The kinematics of the shipped arms (each method, "chain" and "mjx") against C MuJoCo, and the
Panda's published DH table."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from _mujoco_reference import BASE_POSITION, BASE_QUAT, shipped_reference
from vger_jax.arm import (
    KINEMATICS_METHODS,
    MODELS,
    ArmModelError,
    forward_kinematics,
    link_positions,
    load_arm,
    quat_to_matrix,
)

KINEMATICS_TOL_F32 = 2e-5  # m and m/rad: either method in float32 vs C MuJoCo in float64
KINEMATICS_TOL_F64 = 1e-9  # the same with x64 (both float64)
DH_TOL = 1e-9  # m: the MJCF against the DH table, both float64

_fk = jax.jit(forward_kinematics)


def _random_configurations(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(np.asarray(arm.q_lower), np.asarray(arm.q_upper), (n, arm.n_joints))


@pytest.mark.parametrize("method", KINEMATICS_METHODS)
@pytest.mark.parametrize("name", sorted(MODELS))
def test_positions_and_jacobians_match_c_mujoco(name, method):
    arm = load_arm(name, base_position=BASE_POSITION, base_quat=BASE_QUAT, kinematics=method)
    qs = _random_configurations(arm, 6)
    kin = _fk(arm, jnp.asarray(qs, jnp.float32))
    for b, q in enumerate(qs):
        ref_x, ref_j = shipped_reference(name, q)
        np.testing.assert_allclose(kin.sphere_positions[b], ref_x[:-1], atol=KINEMATICS_TOL_F32)
        np.testing.assert_allclose(kin.ee_position[b], ref_x[-1], atol=KINEMATICS_TOL_F32)
        np.testing.assert_allclose(kin.sphere_jacobians[b], ref_j[:-1], atol=KINEMATICS_TOL_F32)
        np.testing.assert_allclose(kin.ee_jacobian[b], ref_j[-1], atol=KINEMATICS_TOL_F32)


@pytest.mark.parametrize("method", KINEMATICS_METHODS)
def test_float64_kinematics_match_c_mujoco(method, x64):
    arm = load_arm("planar3", base_position=BASE_POSITION, base_quat=BASE_QUAT, kinematics=method)
    qs = _random_configurations(arm, 3, seed=1)
    kin = _fk(arm, jnp.asarray(qs))
    assert kin.ee_jacobian.dtype == jnp.float64
    for b, q in enumerate(qs):
        ref_x, ref_j = shipped_reference("planar3", q)
        np.testing.assert_allclose(kin.ee_position[b], ref_x[-1], atol=KINEMATICS_TOL_F64)
        np.testing.assert_allclose(kin.sphere_jacobians[b], ref_j[:-1], atol=KINEMATICS_TOL_F64)


def _panda_dh_tcp(q):
    """The Panda's TCP from Franka's modified-DH table (a, d, alpha per joint), flange
    0.107 m, hand rotated -pi/4 about z with the TCP 0.1034 m out: independent of the MJCF."""
    table = [
        (0, 0.333, 0),
        (0, 0, -np.pi / 2),
        (0, 0.316, np.pi / 2),
        (0.0825, 0, np.pi / 2),
        (-0.0825, 0.384, -np.pi / 2),
        (0, 0, np.pi / 2),
        (0.088, 0, np.pi / 2),
    ]

    def rot_x(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def rot_z(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def trans(x, y, z):
        t = np.eye(4)
        t[:3, 3] = (x, y, z)
        return t

    pose = np.eye(4)
    for (a, d, alpha), theta in zip(table, q):
        pose = pose @ rot_x(alpha) @ trans(a, 0, 0) @ rot_z(theta) @ trans(0, 0, d)
    pose = pose @ trans(0, 0, 0.107) @ rot_z(-np.pi / 4) @ trans(0, 0, 0.1034)
    return pose[:3, 3]


def test_panda_mjcf_follows_the_published_dh_table():
    arm = load_arm("panda")
    m = arm.spec.mj_model
    d = mujoco.MjData(m)
    qs = np.concatenate([arm.home[None], _random_configurations(arm, 20, seed=2)])
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[arm.spec.ee_site_id], _panda_dh_tcp(q), atol=DH_TOL)
    # Franka's "ready" pose puts the TCP at (0.3069, 0, 0.4869) m.
    d.qpos[:] = arm.home
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[arm.spec.ee_site_id], [0.30689, 0.0, 0.48688], atol=1e-4)


def test_panda_limits_and_spheres():
    arm = load_arm("panda")
    np.testing.assert_allclose(arm.q_lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973], atol=1e-6)
    np.testing.assert_allclose(arm.q_upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973], atol=1e-6)
    np.testing.assert_allclose(arm.velocity_limit, [2.175] * 4 + [2.61] * 3, atol=1e-6)
    assert arm.n_joints == 7 and arm.n_spheres == 16
    assert np.all(np.asarray(arm.sphere_radius) > 0)


def test_unknown_model_lists_valid_names():
    with pytest.raises(ArmModelError, match="valid models: panda, planar3"):
        load_arm("ur5")


def test_bad_base_pose_is_rejected():
    with pytest.raises(ArmModelError, match="base_quat"):
        load_arm("planar3", base_quat=(0, 0, 0, 0))
    with pytest.raises(ArmModelError, match="base_position"):
        load_arm("planar3", base_position=(0, np.nan, 0))


def test_link_positions_follow_the_base_pose():
    arm = load_arm("planar3")
    moved = arm.with_base(BASE_POSITION, BASE_QUAT)
    q = np.array([[0.1, 0.2, 0.3], [0.0, -0.5, 1.0]])
    base_frame = link_positions(arm, q)
    world = link_positions(moved, q)
    assert world.shape == (2, arm.spec.mj_model.nbody - 1, 3)
    rotation = np.asarray(quat_to_matrix(BASE_QUAT))
    np.testing.assert_allclose(world, base_frame @ rotation.T + BASE_POSITION, atol=1e-6)
