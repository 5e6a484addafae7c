"""``vger_jax.commands.rollout``: files written, metrics consistent, figures rendered, nothing
written when anything fails; the real UDF loader path on a small saved UDF."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.commands import rollout as command
from vger_jax.commands.rollout import (
    METRICS_FILE,
    ROLLOUT_FIGURE,
    TRAJECTORIES_FILE,
    VECTOR_FIELD_FIGURE,
    rollout_command,
    summarize_rollout,
)
from vger_jax.policy import sphere

OUTPUTS = (TRAJECTORIES_FILE, METRICS_FILE, ROLLOUT_FIGURE, VECTOR_FIELD_FIGURE)


@pytest.fixture
def no_figures(monkeypatch):
    """Skips PNG rendering (covered by test_command_writes_everything) to keep tests fast."""
    import vger_jax.viz.policy_figures as figures

    monkeypatch.setattr(command, "figure_png", lambda fig, dpi=120: b"\x89PNG\r\n\x1a\n")
    monkeypatch.setattr(figures, "rollout_figure", lambda *a, **k: None)
    monkeypatch.setattr(figures, "vector_field_figure", lambda *a, **k: None)


@pytest.fixture
def analytic_udf(monkeypatch):
    """Replaces the UDF loader with an analytic sphere and points on its surface."""
    d = np.random.default_rng(0).normal(size=(500, 3))
    points = 0.3 * d / np.linalg.norm(d, axis=-1, keepdims=True)
    monkeypatch.setattr(command, "_load_udf", lambda udf_dir: (sphere([0.0, 0.0, 0.0], 0.3), points))
    return points


def test_command_writes_everything(tmp_path, analytic_udf):
    out = tmp_path / "run"
    metrics = rollout_command(
        tmp_path / "udf", [0.9, 0.1, 0.0], out=out, random_starts=6, steps=300, dt=0.02, seed=1, integrator="euler"
    )
    for name in OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    with np.load(out / TRAJECTORIES_FILE) as data:
        assert data["trajectories"].shape == (6, 301, 3)
        np.testing.assert_allclose(data["trajectories"][:, 0], data["starts"], atol=1e-6)
        assert np.linalg.norm(data["starts"], axis=-1).min() >= 0.3 + 0.05 - 1e-6  # sampled with clearance
    assert json.loads((out / METRICS_FILE).read_text())["summary"] == metrics["summary"]
    assert metrics["summary"]["reached_fraction"] == 1.0 and metrics["summary"]["collision_fraction"] == 0.0
    assert (out / ROLLOUT_FIGURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "reached 100.0%" in summarize_rollout(metrics, out)


def test_command_reports_problems_and_validates(tmp_path, analytic_udf, no_figures):
    out = tmp_path / "run"
    metrics = rollout_command(
        tmp_path / "udf",
        [0.0, 0.0, 0.1],
        out=out,
        start=[-1.0, 0.1, 0.0],
        steps=20,
        dt=0.02,
        integrator="euler",
        guidance="none",
    )
    assert any("goal" in w and "inside an obstacle" in w for w in metrics["warnings"])
    with pytest.raises(ValueError, match="exactly one"):
        rollout_command(tmp_path / "udf", [0.0, 0.0, 1.0], out=tmp_path / "x")
    with pytest.raises(ValueError, match="goal"):
        rollout_command(tmp_path / "udf", [0.0, 1.0], out=tmp_path / "x", start=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="dt"):
        rollout_command(tmp_path / "udf", [0.0, 0.0, 1.0], out=tmp_path / "x", start=[0.0, 0.0, 0.5], dt=0.0)
    assert not (tmp_path / "x").exists()


def test_nothing_written_when_a_figure_fails(tmp_path, analytic_udf, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("renderer exploded")

    import vger_jax.viz.policy_figures as figures

    monkeypatch.setattr(figures, "rollout_figure", broken)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="exploded"):
        rollout_command(
            tmp_path / "udf", [0.9, 0.1, 0.0], out=out, start=[-1.0, 0.2, 0.0], steps=10, dt=0.02, integrator="euler"
        )
    assert not out.exists() or not any(out.iterdir())


def test_command_on_a_saved_udf(tmp_path, no_figures):
    """The real loader: a small random-initialised SIREN saved with UDF.save (not a trained
    distance field, so only the plumbing and the finiteness of everything are checked)."""
    udf_module = pytest.importorskip("vger_jax.udf")
    config = udf_module.UDFConfig(hidden_layers=2, width=16)
    _, params = udf_module.init_siren(jax.random.key(0), config.hidden_layers, config.width, config.omega0)
    udf = udf_module.UDF(params=params, center=jnp.zeros(3), scale=jnp.ones(()), config=config)
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3)).astype(np.float32)
    udf.save(tmp_path / "udf", training_points=points)
    metrics = rollout_command(
        tmp_path / "udf",
        [0.4, 0.4, 0.0],
        out=tmp_path / "run",
        start=[[-0.5, -0.5, 0.0], [0.5, -0.5, 0.1]],
        steps=50,
        dt=0.02,
        integrator="euler",
        guidance="none",
    )  # a random net has no free space for a geodesic map
    assert metrics["num_starts"] == 2
    assert all((tmp_path / "run" / name).is_file() for name in OUTPUTS)
    assert np.all(np.isfinite(np.asarray(metrics["per_trajectory"]["path_length"])))


def test_guidance_choice_is_recorded(tmp_path, analytic_udf, no_figures):
    """The default (geodesic) and --guidance none both run and say which ran; the closest
    approach to the cloud is measured against the training points (cKDTree)."""
    from scipy.spatial import cKDTree

    kwargs = dict(random_starts=4, steps=200, dt=0.02, seed=1, integrator="euler")
    guided = rollout_command(tmp_path / "udf", [0.9, 0.1, 0.0], out=tmp_path / "g", **kwargs)
    paper = rollout_command(tmp_path / "udf", [0.9, 0.1, 0.0], out=tmp_path / "p", guidance="none", **kwargs)
    assert guided["policy"]["guidance"] == "geodesic" and guided["policy"]["base"] == "geodesic"
    assert guided["policy"]["r_world"] > 0 and guided["policy"]["grid_build_s"] >= 0
    assert guided["timings_s"]["guidance_map"] is not None
    assert paper["policy"]["guidance"] == "none" and paper["policy"]["base"] == "attractor"
    assert "r_world" not in paper["policy"] and paper["timings_s"]["guidance_grid"] is None
    assert json.loads((tmp_path / "p" / METRICS_FILE).read_text())["policy"] == paper["policy"]
    assert "geodesic-guided" in summarize_rollout(guided, tmp_path / "g")
    assert "paper metric policy" in summarize_rollout(paper, tmp_path / "p")
    with np.load(tmp_path / "g" / TRAJECTORIES_FILE) as data:
        expected = cKDTree(analytic_udf).query(data["trajectories"].reshape(-1, 3))[0].reshape(4, -1).min(1)
    np.testing.assert_allclose(guided["per_trajectory"]["closest_cloud_approach"], expected, rtol=1e-9)
    assert guided["summary"]["closest_cloud_approach"] == pytest.approx(expected.min())


def test_guided_goal_inside_obstacle_is_a_clear_error(tmp_path, analytic_udf, no_figures):
    from vger_jax.policy import GoalUnreachableError

    with pytest.raises(GoalUnreachableError):
        rollout_command(tmp_path / "udf", [0.0, 0.0, 0.1], out=tmp_path / "x", start=[-1.0, 0.1, 0.0], steps=20)
    assert not (tmp_path / "x" / METRICS_FILE).exists()
