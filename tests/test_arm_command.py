"""The body of ``vger arm``: files, metrics, figure, and the bad-input messages."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.arm import ArmModelError, JointLimitError
from vger_jax.commands.arm import FIGURE_FILE, METRICS_FILE, TRAJECTORIES_FILE, arm_command, summarize_arm
from vger_jax.udf import UDF, UDFConfig
from vger_jax.udf.siren import init_siren


@pytest.fixture(scope="module")
def udf_dir(tmp_path_factory):
    """A small random SIREN saved as a UDF folder, with a post of training points beside
    the planar arm (the clearance reference). The field is untrained: these tests check
    the command's plumbing, not avoidance quality."""
    config = UDFConfig(hidden_layers=2, width=32)
    _, params = init_siren(jax.random.key(0), config.hidden_layers, config.width, config.omega0)
    rng = np.random.default_rng(0)
    points = np.stack(
        [0.5 + 0.02 * rng.uniform(-1, 1, 500), 0.5 + 0.02 * rng.uniform(-1, 1, 500), rng.uniform(-0.2, 0.2, 500)], -1
    )
    directory = tmp_path_factory.mktemp("udf")
    UDF(params=params, center=jnp.zeros(3), scale=jnp.ones(()), config=config).save(directory, training_points=points)
    return directory


def test_arm_command_writes_trajectories_metrics_and_figure(udf_dir, tmp_path):
    out = tmp_path / "arm"
    metrics = arm_command(
        udf_dir, [0.5, -0.3, 0.0], out=out, model="planar3", batch=2, steps=40, dt=0.02, compare=False, guidance="none"
    )  # an untrained field has no free space for a geodesic map
    assert metrics["policy"]["guidance"] == "none" and "paper metric policy" in summarize_arm(metrics, out)
    assert metrics["kinematics"] == "chain"  # load_arm's default, recorded
    assert json.loads((out / METRICS_FILE).read_text())["summary"] == metrics["summary"]
    assert (out / FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out / TRAJECTORIES_FILE) as data:
        assert data["joints"].shape == (2, 41, 3)
        assert data["sphere_paths"].shape == (2, 41, 6, 3)
        assert data["clearance"].shape == (2, 41, 6)
        assert data["task_path"].shape == (2, 41, 3)
        np.testing.assert_allclose(data["starts"][0], [0.3, 0.9, 0.9])  # the model's home keyframe
    summary = metrics["summary"]
    assert summary["position_limit_violations"] == 0 and summary["velocity_limit_violations"] == 0
    assert set(metrics["modes"]) == {"whole_arm"}
    assert "planar3" in summarize_arm(metrics, out)


def test_arm_command_reports_an_unreachable_goal(udf_dir, tmp_path):
    metrics = arm_command(
        udf_dir,
        [2.0, 0.0, 0.0],
        out=tmp_path / "far",
        model="planar3",
        batch=2,
        steps=40,
        dt=0.02,
        compare=False,
        guidance="none",
    )
    assert any("out of reach" in w for w in metrics["warnings"])
    np.testing.assert_allclose(metrics["closest_reachable_point"], [0.9, 0.0, 0.0], atol=1e-3)


def test_arm_command_bad_input_leaves_no_output(udf_dir, tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(ArmModelError, match="valid models: panda, planar3"):
        arm_command(udf_dir, [0.5, 0.0, 0.0], out=out, model="kuka")
    with pytest.raises(JointLimitError, match="joint1 = 3.0000"):
        arm_command(udf_dir, [0.5, 0.0, 0.0], out=out, model="planar3", q0=[3.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="goal"):
        arm_command(udf_dir, [0.5, np.inf, 0.0], out=out, model="planar3")
    with pytest.raises(ArmModelError, match="kinematics must be one of 'chain', 'mjx'"):
        arm_command(udf_dir, [0.5, 0.0, 0.0], out=out, model="planar3", kinematics="dh")
    assert not out.exists()


@pytest.mark.slow
def test_arm_command_panda_compares_both_controllers(udf_dir, tmp_path):
    metrics = arm_command(
        udf_dir,
        [0.4, 0.3, 0.4],
        out=tmp_path / "panda",
        model="panda",
        steps=40,
        dt=0.02,
        base_position=(0.0, 0.0, -0.3),
        base_yaw=0.3,
        guidance="none",
    )
    assert set(metrics["modes"]) == {"whole_arm", "ee"}
    with np.load(tmp_path / "panda" / TRAJECTORIES_FILE) as data:
        assert data["joints"].shape == (1, 41, 7) and data["compare_joints"].shape == (1, 41, 7)


def test_guided_end_effector_policy_on_an_analytic_field():
    """The end effector follows the guided task-space policy (the default) with whole-arm
    avoidance; the outcome records the policy, and the paper's policy is one argument away."""
    from vger_jax.arm import compute_arm_rollouts, load_arm
    from vger_jax.policy import GuidanceConfig, sphere

    arm = load_arm("planar3")
    field = sphere([0.2, 0.6, 0.0], 0.08)
    kwargs = dict(compare=False, steps=40, dt=0.02, guidance_config=GuidanceConfig(resolution=24))
    guided = compute_arm_rollouts(arm, field, [0.5, -0.3, 0.0], np.asarray(arm.home)[None], **kwargs)
    paper = compute_arm_rollouts(arm, field, [0.5, -0.3, 0.0], np.asarray(arm.home)[None], guidance="none", **kwargs)
    record = guided.policy_record()
    assert record["guidance"] == "geodesic" and record["grid_resolution"] == [24, 24, 24] and record["r_world"] > 0
    assert paper.policy_record()["guidance"] == "none" and "r_world" not in paper.policy_record()
    assert guided.avoidance == "whole_arm" and np.all(np.isfinite(np.asarray(guided.main.result.joints)))
    ee_moved = np.linalg.norm(
        np.asarray(guided.main.result.ee_path)[0, -1] - np.asarray(guided.main.result.ee_path)[0, 0]
    )
    assert ee_moved > 0.05  # the guided policy drives the end effector


def test_arm_path_figure_draws_from_arrays():
    from vger_jax.policy import box
    from vger_jax.viz.arm_figures import arm_path_figure, surface_samples
    from vger_jax.viz.figures import figure_png

    post = box([0.35, 0.25, 0.5], [0.03, 0.03, 0.3])
    samples = surface_samples(post, [0.2, 0.1, 0.1], [0.5, 0.4, 0.9], resolution=24, band=0.02)
    assert len(samples) > 50 and np.all(np.abs(np.asarray(post.signed(jnp.asarray(samples)))) <= 0.02)
    steps, links, spheres = 20, 4, 3
    t = np.linspace(0, 1, steps + 1)[:, None, None]
    link_paths = np.concatenate(
        [np.zeros((steps + 1, 1, 3)), t * np.ones((1, links - 1, 3)) * [[0.1], [0.2], [0.3]]], 1
    )
    fig = arm_path_figure(
        link_paths,
        link_paths[:, 1:],
        np.full(spheres, 0.05),
        link_paths[:, -1],
        goal=np.ones(3) * 0.3,
        joints=np.zeros((steps + 1, 2)),
        q_lower=-np.ones(2),
        q_upper=np.ones(2),
        dt=0.1,
        clearance=np.ones((steps + 1, spheres)),
        task_path=link_paths[:, -1],
        obstacle_points=samples,
        comparison={"label": "ee control", "clearance": np.zeros((steps + 1, spheres)), "ee_path": link_paths[:, -1]},
    )
    assert figure_png(fig)[:4] == b"\x89PNG"
