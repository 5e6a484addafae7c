"""The commands layer: compute -> render -> write as separate pieces, the lock on every
command's folder, and the old import paths (deprecated, still working)."""

from __future__ import annotations

import importlib
import json
import warnings

import numpy as np
import pytest

from vger_jax import layout
from vger_jax.commands import rollout as rollout_cmd
from vger_jax.policy import sphere
from vger_jax.policy.evaluation import RolloutOutcome, compute_rollouts
from vger_jax.storage import RunFolderBusy, run_folder_lock

RADIUS = 0.3


def _surface_points(n: int = 300) -> np.ndarray:
    d = np.random.default_rng(0).normal(size=(n, 3))
    return RADIUS * d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_rollout_pieces_compose_and_write_the_layout(tmp_path):
    field = sphere([0.0, 0.0, 0.0], RADIUS)
    goal = np.array([0.9, 0.1, 0.0])
    starts, source = rollout_cmd.choose_starts(field, _surface_points(), goal, random_starts=4, seed=2)
    assert starts.shape == (4, 3) and source == "random (4, seed 2)"
    assert np.linalg.norm(starts, axis=-1).min() >= RADIUS + 0.05 - 1e-6  # clear of the sphere
    outcome = compute_rollouts(field, goal, starts, steps=300, dt=0.02, integrator="euler")
    assert isinstance(outcome, RolloutOutcome) and outcome.trajectories.shape == (4, 301, 3)
    # the analytic sphere: the policy keeps every trajectory outside it
    assert outcome.summary()["collision_fraction"] == 0.0 and outcome.min_distance.min() > 0
    assert outcome.summary()["reached_fraction"] == np.mean(outcome.reached_step >= 0) > 0
    figures = rollout_cmd.render_rollout_figures(outcome, points=_surface_points(), title="sphere")
    assert set(figures) == {layout.ROLLOUT_FIGURE_FILE, layout.VECTOR_FIELD_FIGURE_FILE}
    metrics = rollout_cmd.rollout_metrics(outcome, udf_dir="analytic", start_source=source)
    out = rollout_cmd.write_rollout_folder(tmp_path / "roll", outcome, figures, metrics)
    assert sorted(p.name for p in out.iterdir()) == sorted(layout.RolloutFolder.FILES)
    assert json.loads(layout.RolloutFolder(out).metrics.read_text())["summary"] == outcome.summary()
    with np.load(layout.RolloutFolder(out).trajectories) as z:
        np.testing.assert_array_equal(z["trajectories"], outcome.trajectories)


def test_a_command_refuses_a_folder_another_writer_holds(tmp_path, monkeypatch):
    monkeypatch.setattr(rollout_cmd, "_load_udf", lambda udf_dir: (sphere([0.0, 0.0, 0.0], RADIUS), None))
    out = tmp_path / "roll"
    with run_folder_lock(out, command="another writer"):
        with pytest.raises(RunFolderBusy, match="another writer"):
            rollout_cmd.rollout_command(tmp_path / "udf", [0.9, 0.0, 0.0], out=out, start=[-0.9, 0.0, 0.0], steps=5)
        assert sorted(p.name for p in out.iterdir()) == [layout.LOCK_FILE]  # nothing written


OLD_NAMES = [
    ("vger_jax.udf.command", "fit_command", "vger_jax.commands.fit"),
    ("vger_jax.policy.command", "rollout_command", "vger_jax.commands.rollout"),
    ("vger_jax.policy.command", "sample_starts", "vger_jax.commands.rollout"),
    ("vger_jax.arm.command", "arm_command", "vger_jax.commands.arm"),
    ("vger_jax.sweep.command", "sweep_command", "vger_jax.commands.sweep"),
    ("vger_jax", "arm_command", "vger_jax.commands.arm"),
    ("vger_jax.arm", "summarize_arm", "vger_jax.commands.arm"),
    ("vger_jax.sweep", "sweep_command", "vger_jax.commands.sweep"),
    ("vger_jax.sweep", "SweepStore", "vger_jax.commands.sweep"),
    ("vger_jax.sweep", "plot_heatmap", "vger_jax.viz.sweep_figures"),
    ("vger_jax.uncertainty", "HallucinatingFusion", "vger_jax.host.hallucination"),
    ("vger_jax.uncertainty.hallucination", "HallucinatingFusion", "vger_jax.host.hallucination"),
    ("vger_jax.scenes.benchmark", "prepare_case", "vger_jax.evaluation.scene_suite"),
    ("vger_jax.viz.viewer", "view_command", "vger_jax.commands.view"),
]


@pytest.mark.parametrize("old, name, new", OLD_NAMES)
def test_old_import_paths_work_and_warn_naming_the_new_place(old, name, new):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = getattr(importlib.import_module(old), name)
    assert value is getattr(importlib.import_module(new), name)
    messages = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert messages and all(new in m for m in messages), messages


def test_old_modules_know_only_the_new_modules_names():
    module = importlib.import_module("vger_jax.udf.command")
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        module.no_such_name
    with pytest.raises(AttributeError):
        importlib.import_module("vger_jax.sweep").no_such_name


def test_the_new_names_import_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for module in (
            "vger_jax.commands.fit",
            "vger_jax.commands.rollout",
            "vger_jax.commands.arm",
            "vger_jax.commands.sweep",
            "vger_jax.commands.view",
            "vger_jax.host.hallucination",
            "vger_jax.evaluation.scene_suite",
            "vger_jax.policy.starts",
            "vger_jax.arm.drive",
        ):
            importlib.import_module(module)
