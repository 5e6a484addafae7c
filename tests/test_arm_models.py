"""Your own robot: MJCF files loaded by path, the conventions' error messages, and the shipped
UR5e (standard DH kinematics) against its published table, its servos, and reaching a goal.

MJX kinematics of every shipped model (the UR5e included) against C MuJoCo is
tests/test_arm_kinematics.py::test_positions_and_jacobians_match_c_mujoco; here the rollout's
own MJX end-effector path is checked against C MuJoCo at its final configuration.
"""

import shutil

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vger_jax.arm import (
    MODELS,
    ArmConfig,
    ArmModelError,
    arm_rollout,
    arm_spec,
    limit_violations,
    load_arm,
    make_controller,
)
from vger_jax.arm.model import CONVENTIONS_DOC, MODELS_DIR
from vger_jax.policy import PolicyConfig, make_policy, sphere

DH_TOL = 1e-9  # m (and rotation entries): the MJCF against the DH table, both float64
KINEMATICS_TOL_F32 = 2e-5  # m: MJX in float32 vs C MuJoCo in float64
REACH_TOL = 0.01  # m: final end-effector error of the reaching rollout
HOLD_TOL = 2e-3  # rad: servos holding the home pose under gravity for 1 s (C MuJoCo)

# Universal Robots' published standard DH table of the UR5e: (a m, d m, alpha rad) per joint.
UR5E_DH = [
    (0.0, 0.1625, np.pi / 2),
    (-0.425, 0.0, 0.0),
    (-0.3922, 0.0, 0.0),
    (0.0, 0.1333, np.pi / 2),
    (0.0, 0.0997, -np.pi / 2),
    (0.0, 0.0996, 0.0),
]


def dh_frames(q, table=UR5E_DH) -> np.ndarray:
    """Standard DH: frames 0..n (n+1, 4, 4), T(i-1, i) = RotZ(theta) TransZ(d) TransX(a) RotX(alpha),
    theta = q_i. Independent of the MJCF."""
    frames = [np.eye(4)]
    for (a, d, alpha), theta in zip(table, q):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        step = np.array(
            [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]]
        )
        frames.append(frames[-1] @ step)
    return np.array(frames)


def _random_configurations(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(np.asarray(arm.q_lower), np.asarray(arm.q_upper), (n, arm.n_joints))


def test_ur5e_mjcf_follows_the_published_dh_table():
    arm = load_arm("ur5e")
    m = arm.spec.mj_model
    d = mujoco.MjData(m)
    bodies = [
        m.body(name).id
        for name in ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
    ]
    for q in np.concatenate([arm.home[None], _random_configurations(arm, 25, seed=3)]):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        frames = dh_frames(q)
        # Body i+1's origin is DH frame i's origin (the hinge of joint i+1 sits there).
        np.testing.assert_allclose(d.xpos[bodies], frames[:6, :3, 3], atol=DH_TOL)
        ee = arm.spec.ee_site_id
        np.testing.assert_allclose(d.site_xpos[ee], frames[6, :3, 3], atol=DH_TOL)
        np.testing.assert_allclose(d.site_xmat[ee].reshape(3, 3), frames[6, :3, :3], atol=DH_TOL)
    # home: upper arm up, forearm level, flange pointing down.
    d.qpos[:] = arm.home
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[arm.spec.ee_site_id], [-0.4919, -0.1333, 0.4879], atol=1e-9)
    np.testing.assert_allclose(d.site_xmat[arm.spec.ee_site_id].reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-9)


def test_ur5e_limits_spheres_and_servos_hold_home():
    arm = load_arm("ur5e")
    assert arm.n_joints == 6 and arm.n_spheres == 13 and arm.spec.has_servos
    two_pi = 6.2832
    np.testing.assert_allclose(arm.q_upper, [two_pi, two_pi, 3.1416, two_pi, two_pi, two_pi], atol=1e-6)
    np.testing.assert_allclose(arm.q_lower, -np.asarray(arm.q_upper), atol=1e-6)
    np.testing.assert_allclose(arm.velocity_limit, [3.1416] * 6, atol=1e-6)  # 180 deg/s, the datasheet's
    assert np.all(np.asarray(arm.sphere_radius) > 0)
    # The position servos hold home under gravity (gravcomp) in C MuJoCo.
    m = arm.spec.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = arm.home
    d.ctrl[:] = np.concatenate([arm.home, np.zeros(6)])
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.max(np.abs(d.qpos - arm.home)) < HOLD_TOL


def test_a_model_file_is_loaded_by_path(tmp_path):
    path = tmp_path / "my_arm.xml"
    shutil.copy(MODELS_DIR / MODELS["planar3"], path)
    arm = load_arm(str(path))
    assert arm.spec.name == "my_arm" and arm.spec.path == path.resolve()
    assert arm.n_joints == 3 and arm.n_spheres == 6
    assert load_arm(path).spec is arm.spec  # cached: the same compiled programs
    # A shipped model given by its path is the shipped model.
    assert arm_spec(MODELS_DIR / MODELS["planar3"]) is arm_spec("planar3")
    # A file changed on disk is read again.
    text = path.read_text().replace('size="0.04"', 'size="0.05"', 1)
    path.write_text(text)
    import os

    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
    changed = load_arm(path)
    assert changed.spec is not arm.spec and float(changed.sphere_radius[0]) == pytest.approx(0.05)


BROKEN = """<mujoco model="broken">
  <compiler angle="radian"/>
  <custom><numeric name="velocity_limit" data="1 0 2"/></custom>
  <worldbody>
    <body name="base">
      <body name="l1"><joint name="j1" range="-1 1"/><geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <site name="sphere_a" type="box" size="0.05 0.05 0.05"/>
        <body name="l2" pos="0.3 0 0"><joint name="j2"/><geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
          <body name="l3" pos="0.2 0 0"><joint name="j3" type="slide" range="0 0.1"/><geom type="sphere" size="0.02"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe><key name="home" qpos="2 0 0"/></keyframe>
  <actuator><motor joint="j1"/></actuator>
</mujoco>
"""


def test_a_broken_model_file_lists_every_problem(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text(BROKEN)
    with pytest.raises(ArmModelError) as info:
        load_arm(path)
    message = str(info.value)
    assert str(path) in message and CONVENTIONS_DOC in message and "7 problems" in message
    for expected in (
        "joints must all be hinges; these are not: j3 (slide)",
        "these have none: j2",
        "no site named 'ee'",
        'must have type="sphere": sphere_a',
        "velocity_limit needs 3 values > 0",
        "keyframe 'home' is outside the joint limits: j1 = 2 not in [-1, 1]",
        "found 1 actuator(s)",
    ):
        assert expected in message, (expected, message)
    # Nothing at all: every required piece is named.
    empty = tmp_path / "empty.xml"
    empty.write_text('<mujoco><worldbody><body name="b"><geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ArmModelError) as info:
        load_arm(str(empty))
    for expected in ("no joints", "no site named 'ee'", "no collision spheres", "no joint speed limits"):
        assert expected in str(info.value)
    not_xml = tmp_path / "garbage.xml"
    not_xml.write_text("<mujoco><worldbody>")
    with pytest.raises(ArmModelError, match="garbage.xml: MuJoCo cannot load it"):
        load_arm(not_xml)
    with pytest.raises(ArmModelError, match="arm model file .*missing.xml does not exist"):
        load_arm(tmp_path / "missing.xml")
    with pytest.raises(ArmModelError, match="is a folder"):
        load_arm(str(tmp_path) + "/")
    with pytest.raises(ArmModelError, match="valid models: panda, planar3, ur5e, or the path of an MJCF file"):
        load_arm("ur10")


def test_optional_home_and_servos(tmp_path):
    """Without a home keyframe the default start is q = 0 clipped into the limits; without
    actuators the kinematic rollout works and dynamics=True is a clear error."""
    text = (MODELS_DIR / MODELS["planar3"]).read_text()
    text = text[: text.index("<keyframe>")] + text[text.index("</actuator>") + len("</actuator>") :]
    text = text.replace('<joint name="joint2" range="-2.6 2.6"/>', '<joint name="joint2" range="0.5 2.6"/>')
    path = tmp_path / "bare.xml"
    path.write_text(text)
    arm = load_arm(path)
    np.testing.assert_allclose(arm.home, [0.0, 0.5, 0.0])
    assert not arm.spec.has_servos
    policy = make_policy(sphere([5.0, 5.0, 5.0], 0.1), jnp.asarray([0.5, 0.2, 0.0]), config=PolicyConfig())
    with pytest.raises(ArmModelError, match="dynamics=True needs the model's servos"):
        arm_rollout(arm, make_controller(policy, ArmConfig()), arm.home, steps=5, dt=0.02, dynamics=True)


@pytest.mark.slow
def test_ur5e_from_a_file_path_reaches_a_goal(tmp_path):
    """The UR5e, loaded as a user's file, driven by whole-arm control past a sphere obstacle
    beside its path to a goal its end effector can reach (C MuJoCo at a known configuration)."""
    path = tmp_path / "robots" / "ur5e_copy.xml"
    path.parent.mkdir()
    shutil.copy(MODELS_DIR / MODELS["ur5e"], path)
    arm = load_arm(path, base_position=(0.1, -0.2, 0.05))
    m = arm.spec.mj_model
    d = mujoco.MjData(m)
    q_goal = arm.home + np.array([0.5, 0.3, -0.4, 0.2, 0.1, 0.0])
    d.qpos[:] = q_goal
    mujoco.mj_kinematics(m, d)
    goal = d.site_xpos[arm.spec.ee_site_id] + np.array([0.1, -0.2, 0.05])
    obstacle = sphere([0.2, 0.4, 0.9], 0.1)  # above and beside the arm, not on the way
    policy = make_policy(obstacle, jnp.asarray(goal, jnp.float32), config=PolicyConfig(gain=2.0, max_speed=0.5))
    controller = make_controller(policy, ArmConfig(avoidance="whole_arm"))
    steps, dt = 120, 0.025
    result = arm_rollout(arm, controller, arm.home, steps=steps, dt=dt, clearance_field=obstacle, record_spheres=False)
    assert float(result.final_ee_error) < REACH_TOL
    assert int(result.reached_step) > 0
    assert float(np.min(result.min_sphere_clearance)) > 0.0
    counts = limit_violations(
        np.asarray(result.joints), arm.q_lower, arm.q_upper, np.asarray(result.joint_velocities), arm.velocity_limit
    )
    assert counts["position_violations"] == 0 and counts["velocity_violations"] == 0
    # The rollout's MJX end effector against C MuJoCo at the final configuration.
    d.qpos[:] = np.asarray(result.joints[-1], np.float64)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(
        result.ee_path[-1], d.site_xpos[arm.spec.ee_site_id] + np.array([0.1, -0.2, 0.05]), atol=KINEMATICS_TOL_F32
    )


@pytest.mark.slow
def test_vger_arm_takes_a_model_path(tmp_path, capsys):
    """`vger arm --model PATH`: a user's file runs (its absolute path is recorded for the
    viewer); a broken one exits 2 with the listed problems."""
    import json

    import jax

    from vger_jax.cli import main
    from vger_jax.udf import UDF, UDFConfig
    from vger_jax.udf.siren import init_siren

    config = UDFConfig(hidden_layers=1, width=16)
    _, params = init_siren(jax.random.key(0), config.hidden_layers, config.width, config.omega0)
    udf_dir = tmp_path / "udf"
    UDF(params=params, center=jnp.zeros(3), scale=jnp.ones(()), config=config).save(udf_dir)
    model = tmp_path / "mine" / "three_links.xml"
    model.parent.mkdir()
    shutil.copy(MODELS_DIR / MODELS["planar3"], model)
    out = tmp_path / "arm"
    code = main(
        [
            "arm",
            str(udf_dir),
            "--goal",
            "0.5",
            "-0.3",
            "0.0",
            "--out",
            str(out),
            "--model",
            str(model),
            "--steps",
            "10",
            "--no-compare",
            "--guidance",
            "none",  # an untrained random field: the paper's attractor (guidance would find no free path)
        ]
    )
    assert code == 0, capsys.readouterr().err
    metrics = json.loads((out / "arm_metrics.json").read_text())
    assert metrics["model"] == str(model.resolve())
    assert load_arm(metrics["model"]).n_joints == 3
    broken = tmp_path / "broken.xml"
    broken.write_text(BROKEN)
    assert (
        main(
            [
                "arm",
                str(udf_dir),
                "--goal",
                "0.5",
                "-0.3",
                "0.0",
                "--out",
                str(tmp_path / "bad"),
                "--model",
                str(broken),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "broken.xml does not follow the vger_jax arm conventions" in err and "no site named 'ee'" in err
    assert not (tmp_path / "bad").exists()
