"""Hyperparameter sweeps: grids, one vmapped compile per shape group, agreement with running
each configuration alone, failures recorded, resume, and the files a sweep writes."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from _cup import CUP_GOAL, cup_field
from _cup import CUP_STARTS as CUP_STARTS_F64
from vger_jax.cloud import PointCloud, save_cloud
from vger_jax.commands import sweep as sweep_cmd
from vger_jax.commands.sweep import SweepMismatchError, summarize_sweep, sweep_command
from vger_jax.policy import GuidanceConfig, PolicyConfig, make_policy, rollout, sphere
from vger_jax.sweep import (
    POLICY_SPACE,
    UDF_SPACE,
    HeldOut,
    PolicyProblem,
    RolloutSettings,
    SweepGridError,
    parse_grid,
    policy_sweep,
    scene_problem,
    udf_sweep,
    validate_grid,
)
from vger_jax.sweep import policy as policy_sweeps
from vger_jax.sweep import udf as udf_sweeps
from vger_jax.sweep.engine import FAILED, OK, plan_groups, run_groups
from vger_jax.sweep.grid import expand_runs
from vger_jax.udf import UDFConfig, fit_udf, udf_accuracy

# A tiny fit: the paper's loss and sampling, a 2x16 SIREN, 30 steps (compiles in seconds).
TINY = UDFConfig(
    n_points=300, surface_batch=150, width=16, hidden_layers=2, steps=30, learning_rates=(1e-3, 3e-4), far_fraction=0.25
)
HELD_OUT = HeldOut.for_config(TINY, n_queries=1000)
# vmapped vs one-by-one: float32 rounding of batched vs unbatched matmuls, carried through
# 30 Adam steps (measured: relative differences below 1e-6).
VMAP_VS_ALONE_RTOL = 1e-4
# Policy metrics, vmapped vs one rollout call per configuration (measured: below 1e-6).
POLICY_ATOL = 1e-5
DIVERGING_LR = 1e8  # Adam steps of this size blow the SIREN's sines up: NaN from step 1


def sphere_cloud(n=400, radius=0.6, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return PointCloud((radius * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32), source="sphere")


# ---------------------------------------------------------------------------- grids


def test_parse_grid_types_values_by_their_config_field():
    grid = parse_grid(["sigma_max=0.05,0.1", "width=16,32", "output=abs", "confidence_percentile=none,10"], UDF_SPACE)
    assert grid == {
        "sigma_max": [0.05, 0.1],
        "width": [16, 32],
        "output": ["abs"],
        "confidence_percentile": [None, 10.0],
    }
    assert all(type(v) is int for v in grid["width"])
    assert parse_grid(["k=5,20", "integrator=euler,rk4", "steps=100"], POLICY_SPACE) == {
        "k": [5.0, 20.0],
        "integrator": ["euler", "rk4"],
        "steps": [100],
    }
    assert validate_grid({"learning-rate": [1e-3]}, UDF_SPACE) == {"learning_rate": [1e-3]}


@pytest.mark.parametrize(
    "entries, space, message",
    [
        (["sigmamax=0.1"], UDF_SPACE, "valid names: alpha_eik, alpha_surf"),
        (["beta=1", "beta=2"], POLICY_SPACE, "twice"),
        (["width=16,"], UDF_SPACE, "empty value"),
        (["width"], UDF_SPACE, "name=v1,v2"),
        (["width=1.5"], UDF_SPACE, "'width': cannot use '1.5'"),
        (["integrator=midpoint"], POLICY_SPACE, "choose one of ['euler', 'rk4']"),
        (["seed=1,2"], UDF_SPACE, "--seeds"),
        (["nn_backend=kdtree"], UDF_SPACE, "brute force"),
        (["k=abc"], POLICY_SPACE, "'k': cannot use 'abc'"),
        (["k=1,1"], POLICY_SPACE, "repeats a value"),
    ],
)
def test_bad_grids_are_refused_with_the_problem_named(entries, space, message):
    with pytest.raises(SweepGridError, match=None) as info:
        parse_grid(entries, space)
    assert message in str(info.value)


def test_every_sweepable_name_is_array_valued_or_static_and_belongs_to_a_config():
    for space in (UDF_SPACE, POLICY_SPACE):
        assert not set(space.array_names) & set(space.static_names)
        assert set(space.names) <= set(space.types)
    udf_fields = {f.name for f in dataclasses.fields(UDFConfig)}
    assert set(UDF_SPACE.names) | set(UDF_SPACE.not_sweepable) == udf_fields | {"learning_rate"}
    policy_fields = {f.name for f in dataclasses.fields(PolicyConfig)} | {
        f.name for f in dataclasses.fields(RolloutSettings)
    }
    assert set(POLICY_SPACE.names) | set(POLICY_SPACE.not_sweepable) == policy_fields | {"seed"}


def test_unknown_kind_is_refused(tmp_path):
    with pytest.raises(SweepGridError, match="choose one of udf, policy"):
        sweep_command("arm", [], 1, tmp_path / "out")


# ---------------------------------------------------------------------------- UDF sweeps


@pytest.fixture(scope="module")
def udf_result():
    """omega0 x learning rate (one of them diverging) x 2 seeds: 8 runs, one group."""
    cloud = sphere_cloud()
    before = udf_sweeps.TRACE_COUNT[0]
    result = udf_sweep(
        cloud,
        {"omega0": [15.0, 25.0], "learning_rate": [1e-3, DIVERGING_LR]},
        seeds=2,
        base=TINY,
        held_out=HELD_OUT,
        progress=False,
    )
    return cloud, result, udf_sweeps.TRACE_COUNT[0] - before


def test_a_shape_sharing_udf_grid_is_one_compile(udf_result):
    _, result, traces = udf_result
    assert traces == 1
    assert len(result.groups) == 1 and len(result.rows()) == 8
    assert result.groups[0].info["configurations_vmapped"] == 8


def test_vmapped_udf_sweep_equals_fitting_each_configuration_alone(udf_result):
    cloud, result, _ = udf_result
    rows = {(r["omega0"], r["learning_rate"], r["seed"]): r for r in result.rows()}
    for omega0, seed in ((15.0, 0), (25.0, 1)):
        row = rows[(omega0, 1e-3, seed)]
        config = TINY.replace(omega0=omega0, seed=seed, nn_backend="brute")
        alone = fit_udf(cloud, config)
        acc = udf_accuracy(
            alone.udf,
            alone.training_points,
            n_queries=HELD_OUT.n_queries,
            sigma_min=HELD_OUT.sigma_min,
            sigma_max=HELD_OUT.sigma_max,
        )
        assert row["status"] == OK
        for name, i in (("final_loss", 0), ("final_fit", 1), ("final_surf", 2), ("final_eik", 3)):
            assert row[name] == pytest.approx(float(alone.history[-1, i]), rel=VMAP_VS_ALONE_RTOL)
        assert row["field_mae"] == pytest.approx(acc["training_distribution"]["all"]["mean"], rel=VMAP_VS_ALONE_RTOL)
        assert row["field_mae_box"] == pytest.approx(acc["uniform_box"]["all"]["mean"], rel=VMAP_VS_ALONE_RTOL)
        assert row["eikonal_abs"] == pytest.approx(acc["training_distribution"]["eikonal_abs"], rel=VMAP_VS_ALONE_RTOL)
    # The seeds and ω0 really reach the fit: every successful run differs.
    ok = [r["final_loss"] for r in result.rows() if r["status"] == OK]
    assert len(set(ok)) == len(ok) == 4


def test_a_diverging_configuration_is_recorded_failed_and_the_others_succeed(udf_result):
    _, result, _ = udf_result
    for row in result.rows():
        if row["learning_rate"] == DIVERGING_LR:
            assert row["status"] == FAILED
            assert "non-finite loss from step" in row["reason"]
            assert row["field_mae"] is None and row["first_nonfinite_step"] >= 0
        else:
            assert row["status"] == OK and np.isfinite(row["field_mae"])
    best = result.best()
    assert best["learning_rate"] == 1e-3 and best["n_ok"] == 2
    failed_points = [s for s in result.summary() if s["learning_rate"] == DIVERGING_LR]
    assert all(s["n_ok"] == 0 and s["field_mae_mean"] is None for s in failed_points)


def test_an_invalid_combination_is_recorded_failed_without_stopping_the_group():
    runs = expand_runs(validate_grid({"sigma_min": [0.01], "sigma_max": [0.005, 0.1]}, UDF_SPACE), [0])
    groups = plan_groups(runs, UDF_SPACE, lambda run: udf_sweeps.udf_config_for(TINY, run))
    assert len(groups) == 1
    assert groups[0].errors[0].startswith("invalid configuration: invalid UDFConfig: need 0 < sigma_min <= sigma_max")
    assert groups[0].errors[1] is None and groups[0].valid == [1]


def test_learning_rate_scales_the_whole_schedule():
    run = expand_runs({"learning_rate": [2e-3]}, [3])[0]
    config = udf_sweeps.udf_config_for(TINY, run)
    assert config.learning_rates == pytest.approx((2e-3, 2e-3 * 0.3))
    assert config.seed == 3 and config.nn_backend == "brute"


# ---------------------------------------------------------------------------- engine


def test_a_group_that_raises_fails_its_runs_and_the_next_group_still_runs():
    runs = expand_runs(validate_grid({"width": [8, 16], "omega0": [10.0, 20.0]}, UDF_SPACE), [0])
    groups = plan_groups(runs, UDF_SPACE, lambda run: udf_sweeps.udf_config_for(TINY, run))
    assert [g.key for g in groups] == [{"width": 8}, {"width": 16}]
    from vger_jax.sweep.engine import GroupResult, RunResult

    def run_group(group):
        if group.index == 0:
            raise RuntimeError("RESOURCE_EXHAUSTED: out of memory")
        return GroupResult(
            group.index,
            group.key,
            [r.index for r in group.runs],
            [RunResult(OK, "", {"field_mae": 0.1}) for _ in group.runs],
        )

    results = run_groups(groups, run_group, metric_names=["field_mae"], progress=False)
    assert [r.status for r in results[0].results] == [FAILED, FAILED]
    assert results[0].results[0].reason == "RuntimeError: RESOURCE_EXHAUSTED: out of memory"
    assert [r.status for r in results[1].results] == [OK, OK]

    def interrupted(group):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_groups(groups, interrupted, metric_names=["field_mae"], progress=False)


# ---------------------------------------------------------------------------- the command: files and resume


def test_sweep_command_resumes_after_an_interruption_and_refuses_another_grid(tmp_path, monkeypatch):
    cloud_path = save_cloud(tmp_path / "sphere.xyz", sphere_cloud())
    out = tmp_path / "sweep"
    grid = ["width=8,16", "sigma_max=0.05,0.1", "hidden_layers=2", "n_points=300", "surface_batch=150"]
    real = udf_sweeps.run_udf_group
    calls = []

    def flaky(group, *args, **kwargs):
        calls.append(group.index)
        if group.index == 1 and calls.count(1) == 1:
            raise KeyboardInterrupt  # the user stops the sweep during the second group
        return real(group, *args, **kwargs)

    monkeypatch.setattr(udf_sweeps, "run_udf_group", flaky)
    kwargs = dict(cloud=cloud_path, steps=20, held_out_queries=500, progress=False)
    with pytest.raises(KeyboardInterrupt):
        sweep_command("udf", grid, 2, out, **kwargs)
    assert (out / "groups" / "group_000.json").is_file()
    assert not (out / "groups" / "group_001.json").exists()
    assert not (out / sweep_cmd.JSON_FILE).exists() and not (out / sweep_cmd.CSV_FILE).exists()

    traces = udf_sweeps.TRACE_COUNT[0]
    report = sweep_command("udf", grid, 2, out, **kwargs)
    assert calls == [0, 1, 1]  # group 0 was not evaluated again
    assert udf_sweeps.TRACE_COUNT[0] - traces == 1
    assert report["resumed_groups"] == 1 and report["n_groups"] == 2 and report["n_failed"] == 0

    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + 8
    assert csv_lines[0].startswith("run,group,seed,width,sigma_max,hidden_layers")
    stored = json.loads((out / "sweep.json").read_text())
    assert stored["n_runs"] == 8 and len(stored["summary"]) == 4 and stored["synthetic"] is False
    assert stored["grid"]["steps"] == [20] and stored["base"]["n_points"] == 4000  # the quick preset, modified
    assert all(r["status"] == "ok" and r["field_mae"] > 0 for r in stored["runs"])
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "8 runs in 2 group(s) (1 compiled now, 1 resumed); 0 failed" in summarize_sweep(report, out)

    again = sweep_command("udf", grid, 2, out, **kwargs)  # finished: nothing is recomputed
    assert calls == [0, 1, 1] and again["resumed_groups"] == 2
    from vger_jax.tracking import read_history

    history = read_history(out / "history.csv")  # one row per finished group, none duplicated by the resume
    assert history["step"].tolist() == [0, 1] and history["runs"].tolist() == [4.0, 4.0]
    assert history["ok"].tolist() == [4.0, 4.0] and np.all(history["run_s"] > 0)

    with pytest.raises(
        SweepMismatchError, match=r"holds a different sweep \(grid.sigma_max: \[0.05, 0.1\] -> \[0.05, 0.2\]"
    ):
        sweep_command("udf", [g.replace("0.05,0.1", "0.05,0.2") for g in grid], 2, out, **kwargs)
    with pytest.raises(SweepMismatchError, match="seeds"):
        sweep_command("udf", grid, 3, out, **kwargs)
    with pytest.raises(SweepGridError, match="steps is given twice"):
        sweep_command("udf", grid + ["steps=5"], 2, out, **kwargs)


def test_sweep_command_refuses_a_folder_of_other_files(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not a `vger sweep`"):
        sweep_command("udf", ["steps=1"], 1, tmp_path)


# ---------------------------------------------------------------------------- policy sweeps

SPHERE_RADIUS = 0.3
GOAL = np.array([0.8, 0.05, 0.0], np.float32)
STARTS = np.array([[-0.8, y, z] for y in (-0.1, 0.0, 0.12) for z in (-0.05, 0.08)], np.float32)
SETTINGS = RolloutSettings(steps=150, dt=0.02, integrator="euler", goal_tolerance=0.02, robot_radius=0.02)


@pytest.fixture(scope="module")
def policy_result():
    problem = PolicyProblem(
        field=sphere((0.0, 0.0, 0.0), SPHERE_RADIUS),
        goals=GOAL[None],
        lo=-np.ones(3),
        hi=np.ones(3),
        starts=STARTS,
        source="analytic sphere",
    )
    before = policy_sweeps.TRACE_COUNT[0]
    result = policy_sweep(
        problem, {"k": [0.05, 20.0, -1.0], "beta": [10.0, 100.0]}, base_rollout=SETTINGS, progress=False
    )
    return result, policy_sweeps.TRACE_COUNT[0] - before


def test_vmapped_policy_sweep_equals_rolling_out_each_configuration_alone(policy_result):
    result, traces = policy_result
    assert traces == 1
    field = sphere((0.0, 0.0, 0.0), SPHERE_RADIUS)
    rows = [r for r in result.rows() if r["k"] > 0]
    assert len(rows) == 4
    for row in rows:
        policy = make_policy(field, jnp.asarray(GOAL), config=PolicyConfig(k=row["k"], beta=row["beta"]))
        traj = np.asarray(
            rollout(
                policy,
                jnp.asarray(STARTS),
                steps=SETTINGS.steps,
                dt=SETTINGS.dt,
                integrator=SETTINGS.integrator,
                goal_tolerance=SETTINGS.goal_tolerance,
            ).trajectories
        )
        clearance = (np.linalg.norm(traj.astype(np.float64), axis=-1) - SPHERE_RADIUS).min(axis=1)  # analytic, signed
        reached = np.linalg.norm(traj[:, -1] - GOAL, axis=-1) <= SETTINGS.goal_tolerance
        collided = clearance < SETTINGS.robot_radius
        length = np.linalg.norm(np.diff(traj.astype(np.float64), axis=1), axis=-1).sum(axis=1)
        assert row["status"] == OK
        assert row["success_rate"] == pytest.approx(np.mean(reached & ~collided), abs=POLICY_ATOL)
        assert row["collision_rate"] == pytest.approx(np.mean(collided), abs=POLICY_ATOL)
        assert row["reached_rate"] == pytest.approx(np.mean(reached), abs=POLICY_ATOL)
        assert row["min_clearance"] == pytest.approx(clearance.min(), abs=POLICY_ATOL)
        assert row["mean_path_length"] == pytest.approx(length.mean(), abs=POLICY_ATOL)
    # The grid matters: a weak metric (k = 0.05, beta = 100) cuts closer than the paper's.
    by = {(r["k"], r["beta"]): r for r in rows}
    assert by[(0.05, 100.0)]["min_clearance"] < by[(20.0, 10.0)]["min_clearance"]


def test_an_invalid_policy_gain_is_recorded_failed(policy_result):
    result, _ = policy_result
    bad = [r for r in result.rows() if r["k"] < 0]
    assert len(bad) == 2
    assert all(r["status"] == FAILED and "k must be finite and > 0" in r["reason"] for r in bad)
    assert all(r["success_rate"] is None for r in bad)


def test_policy_sweep_heatmap_and_lines():
    from vger_jax.sweep.engine import GroupResult, RunResult
    from vger_jax.sweep.table import SweepResult
    from vger_jax.viz.sweep_figures import sweep_figure

    grid = {"k": [5.0, 20.0], "beta": [50.0, 100.0]}
    runs = expand_runs(grid, [0, 1])
    values = {r.index: 0.1 * r.index for r in runs}
    results = [
        RunResult(OK, "", {"success_rate": values[r.index]})
        if r.values["k"] == 5.0
        else RunResult(FAILED, "boom", {"success_rate": None})
        for r in runs
    ]
    result = SweepResult(
        "policy",
        grid,
        [0, 1],
        runs,
        [GroupResult(0, {}, [r.index for r in runs], results)],
        ("success_rate",),
        ("success_rate", "max"),
    )
    arr = result.mean_array("success_rate", ["k", "beta"])
    assert arr[0] == pytest.approx([0.05, 0.25]) and np.all(np.isnan(arr[1]))
    assert result.best()["beta"] == 100.0
    fig = sweep_figure(result, ["success_rate"])
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts.count("failed") == 2 and "0.05" in texts
    line_result = SweepResult(
        "policy",
        {"k": grid["k"]},
        [0],
        expand_runs({"k": grid["k"]}, [0]),
        [GroupResult(0, {}, [0, 1], [RunResult(OK, "", {"success_rate": 0.5})] * 2)],
        ("success_rate",),
        ("success_rate", "max"),
    )
    fig = sweep_figure(line_result)
    assert len(fig.axes[0].lines) >= 1 and fig.axes[0].get_xlabel() == "k"


def test_scene_problem_draws_free_starts_in_the_normalised_frame():
    problem = scene_problem("stone", n_starts=6, min_start_clearance=0.05)
    starts, goals = problem.starts_and_goals(seed=0)
    assert starts.shape == goals.shape == (6, 3)
    assert np.all(np.abs(starts) <= 1.0 + 1e-6)
    assert np.all(np.asarray(problem.field.signed(jnp.asarray(starts))) >= 0.05)
    assert {tuple(g) for g in goals} == {tuple(g) for g in np.asarray(problem.goals, np.float32)}
    again, _ = problem.starts_and_goals(seed=0)
    other, _ = problem.starts_and_goals(seed=1)
    assert np.array_equal(starts, again) and not np.array_equal(starts, other)


def test_policy_sweep_command_on_a_udf_folder_writes_the_table(tmp_path):
    import jax

    from vger_jax.udf import init_udf

    config = UDFConfig(width=8, hidden_layers=1)
    init_udf(jax.random.key(0), config).save(tmp_path / "fit", training_points=sphere_cloud(50).points)
    out = tmp_path / "sweep"
    grid = ["k=5,20", "steps=40", "integrator=euler", "dt=0.05", "robot_radius=0.0"]
    report = sweep_command(
        "policy",
        grid,
        2,
        out,
        udf_dir=tmp_path / "fit",
        goal=(0.5, 0.0, 0.0),
        starts=3,
        min_start_clearance=0.0,
        progress=False,
    )
    assert report["n_runs"] == 4 and report["n_groups"] == 1 and report["n_failed"] == 0
    assert report["synthetic"] is False and report["data"]["frame"].startswith("the UDF's normalised units")
    assert report["guidance"] == "none" and report["frame_scale"] > 0
    stored = json.loads((out / "sweep.json").read_text())
    assert [s["k"] for s in stored["summary"]] == [5.0, 20.0] and all(s["n_ok"] == 2 for s in stored["summary"])
    assert len((out / "sweep.csv").read_text().splitlines()) == 1 + 4
    # The guided policy: recorded in the spec and the report, whatever the rows say.
    guided = sweep_command(
        "policy",
        ["k=20", "steps=20", "integrator=euler", "dt=0.05", "robot_radius=0.0"],
        1,
        tmp_path / "guided",
        udf_dir=tmp_path / "fit",
        goal=(0.5, 0.0, 0.0),
        starts=2,
        min_start_clearance=0.0,
        progress=False,
        guidance="geodesic",
        guidance_config=GuidanceConfig(resolution=16),
    )
    spec = json.loads((tmp_path / "guided" / "sweep_spec.json").read_text())
    assert spec["guidance"] == guided["guidance"] == "geodesic" and spec["guidance_config"]["resolution"] == 16
    assert guided["guidance_info"]["grid_resolution"] == [16, 16, 16] and guided["n_runs"] == 1
    with pytest.raises(ValueError, match="guidance belongs to a policy sweep"):
        sweep_command("udf", ["steps=2"], 1, tmp_path / "u", guidance="geodesic", progress=False)
    with pytest.raises(ValueError, match="needs a goal"):
        sweep_command("policy", grid, 1, tmp_path / "other", udf_dir=tmp_path / "fit", progress=False)
    with pytest.raises(ValueError, match="exactly one of udf_dir"):
        sweep_command("policy", grid, 1, tmp_path / "other", progress=False)


def test_a_sweep_sharded_over_a_mesh_equals_the_plain_vmapped_sweep(policy_result):
    """The configuration axis through vger_jax.parallel.batch_map (a mesh of the local
    devices; the multi-device case is tests/test_parallel.py's) gives the same table."""
    from vger_jax.parallel import make_mesh
    from vger_jax.sweep import mesh_sweep_fn

    plain, _ = policy_result
    problem = PolicyProblem(
        field=sphere((0.0, 0.0, 0.0), SPHERE_RADIUS),
        goals=GOAL[None],
        lo=-np.ones(3),
        hi=np.ones(3),
        starts=STARTS,
        source="analytic sphere",
    )
    sharded = policy_sweep(
        problem,
        {"k": [0.05, 20.0, -1.0], "beta": [10.0, 100.0]},
        base_rollout=SETTINGS,
        progress=False,
        sweep_fn=mesh_sweep_fn("policy", make_mesh()),
    )
    for a, b in zip(plain.rows(), sharded.rows()):
        assert a["status"] == b["status"]
        for key in ("success_rate", "collision_rate", "min_clearance", "mean_path_length"):
            assert (a[key] is None and b[key] is None) or a[key] == pytest.approx(b[key], abs=POLICY_ATOL), key


# ---------------------------------------------------------------------------- guidance and frame


def _cup(center=(0.0, 0.0, 0.0), scale=1.0):
    """A U open towards -x (a cup on its side), seen in a world frame x = center + scale x_n."""
    from vger_jax.policy import fields as F

    return F.framed_field(cup_field(), np.asarray(center, np.float64), scale)


CUP_STARTS = CUP_STARTS_F64.astype(np.float32)  # facing its bottom
CUP_SETTINGS = RolloutSettings(steps=1200, dt=0.01, integrator="euler", goal_tolerance=0.02, robot_radius=0.02)
FRAME_ATOL = 1e-4  # float32 metrics of a scene scaled by 7.3 and shifted, in policy units


def _cup_problem(center=(0.0, 0.0, 0.0), scale=1.0):
    c = np.asarray(center, np.float64)
    return PolicyProblem(
        field=_cup(c, scale),
        goals=(c + scale * CUP_GOAL)[None],
        lo=c - 1.5 * scale,
        hi=c + 1.5 * scale,
        starts=(c + scale * CUP_STARTS).astype(np.float32),
        source="analytic cup",
    )


@pytest.fixture(scope="module")
def cup_sweeps():
    grid = {"beta": [100.0, 60.0]}
    kw = dict(base_rollout=CUP_SETTINGS, progress=False)
    return {
        "paper": policy_sweep(_cup_problem(), grid, **kw),
        "guided": policy_sweep(_cup_problem(), grid, guidance="geodesic", **kw),
        "guided_scaled": policy_sweep(_cup_problem((3.0, -2.0, 11.0), 7.3), grid, guidance="geodesic", **kw),
    }


@pytest.mark.slow
def test_guided_policy_sweep_reaches_where_the_paper_stalls_and_records_which_ran(cup_sweeps):
    from vger_jax.policy import make_guided_policy

    paper, guided = cup_sweeps["paper"], cup_sweeps["guided"]
    assert paper.meta["guidance"] == "none" and guided.meta["guidance"] == "geodesic"
    assert guided.meta["guidance_info"]["maps_built"] == 2  # r follows beta: one map per (r, goal)
    assert all(r["reached_rate"] == 0.0 for r in paper.rows())  # stalls inside the cup
    assert all(r["status"] == OK and r["success_rate"] == 1.0 for r in guided.rows())
    # A row is the guided policy rolled out alone, on the same grid box and resolution.
    row = next(r for r in guided.rows() if r["beta"] == 60.0)
    lo, hi = guided.meta["guidance_info"]["grid_box"]
    policy = make_guided_policy(_cup(), CUP_GOAL, lower=lo, upper=hi, config=PolicyConfig(beta=60.0))
    traj = np.asarray(
        rollout(
            policy,
            jnp.asarray(CUP_STARTS),
            steps=CUP_SETTINGS.steps,
            dt=CUP_SETTINGS.dt,
            integrator="euler",
            goal_tolerance=CUP_SETTINGS.goal_tolerance,
        ).trajectories
    )
    clear = np.asarray(_cup().signed(jnp.asarray(traj))).min(axis=1)
    length = np.linalg.norm(np.diff(traj.astype(np.float64), axis=1), axis=-1).sum(axis=1)
    assert row["min_clearance"] == pytest.approx(clear.min(), abs=POLICY_ATOL)
    assert row["mean_path_length"] == pytest.approx(length.mean(), abs=POLICY_ATOL)


@pytest.mark.slow
def test_policy_sweep_runs_in_the_fields_frame(cup_sweeps):
    """The same cup scaled by 7.3 and shifted: k, beta, eps, the speed, the tolerance, the
    radius and the reported lengths are in its normalised units, so the table is the same."""
    a, b = cup_sweeps["guided"], cup_sweeps["guided_scaled"]
    assert b.meta["frame_scale"] == pytest.approx(7.3) and a.meta["frame_scale"] == 1.0
    for ra, rb in zip(a.rows(), b.rows()):
        for key in policy_sweeps.POLICY_METRICS:
            assert ra[key] == pytest.approx(rb[key], abs=FRAME_ATOL), key


def test_guided_sweep_with_an_unreachable_goal_records_the_configuration_failed():
    problem = PolicyProblem(
        field=_cup(),
        goals=np.array([[0.3, 0.0, 0.0]]),
        lo=-1.5 * np.ones(3),
        hi=1.5 * np.ones(3),
        starts=CUP_STARTS[:1],
    )  # the goal is inside the cup's bottom
    settings = RolloutSettings(steps=5, dt=0.01, integrator="euler")
    result = policy_sweep(problem, {"k": [20.0]}, base_rollout=settings, progress=False, guidance="geodesic")
    (row,) = result.rows()
    assert row["status"] == FAILED and "guidance:" in row["reason"] and "inside an obstacle" in row["reason"]
    with pytest.raises(ValueError, match="guidance must be one of"):
        policy_sweep(problem, {"k": [20.0]}, base_rollout=settings, progress=False, guidance="straight")
