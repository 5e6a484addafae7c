"""End-to-end fits on analytic shapes, persistence, resume, determinism, bad input."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.cloud import PointCloud
from vger_jax.udf import UDF, RunMismatchError, UDFConfig, UDFFormatError, fit_udf, udf_accuracy

# A small but real recipe: the paper's loss and sampling, a narrower SIREN, fewer steps.
TINY = UDFConfig(
    n_points=1500,
    surface_batch=750,
    width=64,
    hidden_layers=3,
    omega0=25.0,
    steps=400,
    steps_per_chunk=100,
    learning_rates=(1e-3, 3e-4, 1e-4, 5e-5),
)


def sphere_points(n, radius=0.6, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return (radius * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def box_surface_points(n, half=(0.5, 0.3, 0.2), seed=0):
    rng = np.random.default_rng(seed)
    half = np.asarray(half)
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    axis = rng.choice(3, n, p=areas / areas.sum())
    pts = rng.uniform(-1, 1, (n, 3)) * half
    pts[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1, 1) * half[axis]
    return pts.astype(np.float32), half


def analytic_sphere_udf(x, radius):
    return np.abs(np.linalg.norm(x, axis=-1) - radius)


def analytic_box_udf(x, half):
    q = np.abs(x) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(-1), 0)
    return np.abs(outside + inside)


@pytest.fixture(scope="module")
def sphere_fit():
    # Scaled and shifted on purpose: the field must answer in the cloud's own units.
    pts = sphere_points(3000) * 2.0 + np.array([1.0, -2.0, 0.5], np.float32)
    return pts, fit_udf(PointCloud(pts), TINY)


SPHERE_MAE_USER_UNITS = 0.03  # 1.25% of the 2.4 diameter: a 400-step, width-64 fit (measured 0.018)


def test_sphere_fit_approximates_the_analytic_udf_in_user_units(sphere_fit):
    pts, res = sphere_fit
    rng = np.random.default_rng(5)
    centre = np.array([1.0, -2.0, 0.5])
    q = centre + sphere_points(2000, seed=9) * 2.0 + rng.normal(0, 0.05, (2000, 3))
    f = np.asarray(res.udf(jnp.asarray(q, jnp.float32)))
    ref = analytic_sphere_udf(q - centre, 1.2)
    assert np.mean(np.abs(f - ref)) < SPHERE_MAE_USER_UNITS
    assert res.history.shape == (TINY.total_steps, 4)
    assert res.history[-50:, 0].mean() < 0.2 * res.history[:50, 0].mean()


def test_box_surface_fit_approximates_the_analytic_udf():
    pts, half = box_surface_points(3000)
    res = fit_udf(PointCloud(pts), TINY)
    rng = np.random.default_rng(1)
    q = pts[rng.integers(0, len(pts), 2000)] + rng.normal(0, 0.03, (2000, 3))
    err = np.abs(np.asarray(res.udf(jnp.asarray(q, jnp.float32))) - analytic_box_udf(q, half))
    assert err.mean() < 0.02


def test_accuracy_report_structure_and_sanity(sphere_fit):
    pts, res = sphere_fit
    acc = udf_accuracy(res.udf, res.training_points, n_queries=4000)
    td = acc["training_distribution"]
    assert set(td["bands"]) == {"d<0.005", "0.005<=d<0.02", "d>=0.02"}
    assert sum(b["count"] for b in td["bands"].values()) == 4000
    assert td["all"]["mean"] < 0.02 and acc["surface_mean_abs_f"] < 0.02
    assert 0.5 < td["abs_cos_grad_vs_nn_direction"] <= 1.0
    assert acc["uniform_box"]["eikonal_abs"] < 0.5


def test_udf_is_jit_vmap_and_grad_able(sphere_fit):
    _, res = sphere_fit
    udf = res.udf
    x = jnp.asarray([[1.0, -2.0, 0.5 + 1.5], [2.5, -2.0, 0.5]], jnp.float32)
    jitted = jax.jit(lambda u, x: u(x))(udf, x)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(udf(x)), atol=1e-6)  # fused vs op-by-op float32
    g = jax.vmap(jax.grad(udf))(x)
    assert g.shape == (2, 3) and bool(jnp.all(jnp.isfinite(g)))
    pgrad = jax.grad(lambda u: u(x).sum())(udf)
    assert jax.tree.structure(pgrad.params) == jax.tree.structure(udf.params)


def test_save_load_identity(sphere_fit, tmp_path):
    _, res = sphere_fit
    res.udf.save(tmp_path / "u", training_points=res.training_points)
    loaded = UDF.load(tmp_path / "u")
    for a, b in zip(jax.tree.leaves(res.udf.params), jax.tree.leaves(loaded.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert loaded.config == res.udf.config
    x = jnp.asarray(np.random.default_rng(0).normal(size=(64, 3)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(loaded(x)), np.asarray(res.udf(x)))


def test_load_refuses_missing_corrupt_or_altered(sphere_fit, tmp_path):
    _, res = sphere_fit
    with pytest.raises(UDFFormatError, match="not a UDF folder"):
        UDF.load(tmp_path)
    d = res.udf.save(tmp_path / "u")
    (d / "udf_params.msgpack").write_bytes(b"garbage")
    with pytest.raises(UDFFormatError, match="do not match"):
        UDF.load(d)
    (d / "udf.json").write_text("{not json")
    with pytest.raises(UDFFormatError, match="corrupt JSON"):
        UDF.load(d)


RESUME = UDFConfig(n_points=400, surface_batch=200, width=32, steps=60, steps_per_chunk=10, checkpoint_every=1)


class _Interrupt(Exception):
    pass


def test_interrupted_fit_resumes_to_the_uninterrupted_result(tmp_path):
    cloud = PointCloud(sphere_points(400))
    full = fit_udf(cloud, RESUME)

    def stop_after_30(step, losses):
        if step >= 30:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        fit_udf(cloud, RESUME, checkpoint_dir=tmp_path / "ck", on_chunk=stop_after_30)
    resumed = fit_udf(cloud, RESUME, checkpoint_dir=tmp_path / "ck")
    assert resumed.report["resumed_from_step"] == 30
    for a, b in zip(jax.tree.leaves(full.udf.params), jax.tree.leaves(resumed.udf.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(full.history, resumed.history)


def test_checkpoint_of_a_different_run_is_refused(tmp_path):
    cloud = PointCloud(sphere_points(400))
    fit_udf(cloud, RESUME.replace(steps=10), checkpoint_dir=tmp_path / "ck")
    with pytest.raises(RunMismatchError, match="different run.*seed"):
        fit_udf(cloud, RESUME.replace(steps=10, seed=1), checkpoint_dir=tmp_path / "ck")
    with pytest.raises(RunMismatchError, match="point cloud differs"):
        fit_udf(PointCloud(sphere_points(400, seed=2)), RESUME.replace(steps=10), checkpoint_dir=tmp_path / "ck")


def test_same_seed_same_field_and_different_seed_different_field():
    cloud = PointCloud(sphere_points(400))
    cfg = RESUME.replace(steps=20)
    a, b = fit_udf(cloud, cfg), fit_udf(cloud, cfg)
    c = fit_udf(cloud, cfg.replace(seed=1))
    la, lb, lc = (jax.tree.leaves(r.udf.params)[0] for r in (a, b, c))
    np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))
    assert not np.array_equal(np.asarray(la), np.asarray(lc))


def test_brute_and_kdtree_backends_agree():
    cloud = PointCloud(sphere_points(400))
    cfg = RESUME.replace(steps=20)
    a = fit_udf(cloud, cfg.replace(nn_backend="kdtree"))
    b = fit_udf(cloud, cfg.replace(nn_backend="brute"))
    np.testing.assert_allclose(a.history, b.history, rtol=1e-4, atol=1e-7)


# The explicit step (UDFConfig.step = "explicit", siren_grad.fused_udf_loss) against the
# autodiff step, float32, one step from the same state on the same batch (measured at width
# 64: losses 1.2e-7 relative, gradients 4.7e-7 of their largest entry, parameters 5.6e-9).
STEP_LOSS_RTOL = 1e-6
STEP_GRAD_ATOL = 1e-5  # times the largest |gradient| entry
# Adam's first update is lr·g/(|g| + eps): only a gradient entry whose sign flips at rounding
# level could move a parameter by ~2·lr; none on this batch, so the parameters agree to rounding.
STEP_PARAM_ATOL = 1e-7


def test_explicit_step_matches_autodiff():
    """One step of each from the same state: same loss terms, gradients and parameters. (The
    explicit pass's input gradient against float64 autodiff and finite differences, and its
    parameter gradient against the library's: tests/test_siren_grad.py.)"""
    from vger_jax.udf.sampling import sample_chunk
    from vger_jax.udf.targets import brute_targets
    from vger_jax.udf.train import init_state, make_train_chunk, step_loss

    config = UDFConfig.quick(n_points=512, surface_batch=256, width=64, steps=1, steps_per_chunk=1)
    points = jnp.asarray(np.random.default_rng(7).uniform(-1, 1, (512, 3)), jnp.float32)
    batches = sample_chunk(points, config, jnp.int32(0), 1)
    targets = brute_targets(batches.queries, points)
    runs = {}
    for kind in ("autodiff", "explicit"):
        cfg = config.replace(step=kind)
        grad = jax.jit(jax.grad(step_loss(cfg), has_aux=True))
        g, _ = grad(init_state(cfg).params, surface=batches.surface[0], queries=batches.queries[0], targets=targets[0])
        state, losses = make_train_chunk(cfg)(init_state(cfg), batches, targets)
        runs[kind] = (g, state, np.asarray(losses))
    (g_a, s_a, l_a), (g_e, s_e, l_e) = runs["autodiff"], runs["explicit"]
    np.testing.assert_allclose(l_e, l_a, rtol=STEP_LOSS_RTOL)
    for a, b in zip(jax.tree.leaves(g_e), jax.tree.leaves(g_a)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=STEP_GRAD_ATOL * float(jnp.abs(b).max()))
    for a, b in zip(jax.tree.leaves(s_e.params), jax.tree.leaves(s_a.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=STEP_PARAM_ATOL)
    assert int(s_e.step) == int(s_a.step) == 1


def test_explicit_step_fit_follows_the_autodiff_fit_and_bad_step_is_refused():
    cloud = PointCloud(sphere_points(400))
    cfg = RESUME.replace(steps=20)
    a = fit_udf(cloud, cfg.replace(step="autodiff"))
    b = fit_udf(cloud, cfg.replace(step="explicit"))
    np.testing.assert_allclose(b.history, a.history, rtol=1e-4, atol=1e-7)  # as the two NN backends
    with pytest.raises(ValueError, match="step must be one of autodiff, explicit"):
        UDFConfig(step="fused")  # pyright: ignore[reportArgumentType]


def test_fewer_points_than_the_batch_samples_with_replacement_and_says_so():
    cloud = PointCloud(sphere_points(120), source="small.ply")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = fit_udf(cloud, RESUME.replace(steps=10))
    messages = " ".join(str(w.message) for w in caught)
    assert "small.ply" in messages and "120 points" in messages and "with replacement" in messages
    assert res.report["surface_batch_with_replacement"]
    assert res.report["warnings"]


def test_flat_and_collinear_clouds_fit_without_dividing_by_zero(rng):
    flat = np.c_[rng.uniform(-1, 1, (400, 2)), np.zeros(400)].astype(np.float32)
    line = np.c_[np.linspace(0, 1, 400), np.zeros((400, 2))].astype(np.float32)
    for pts in (flat, line):
        res = fit_udf(PointCloud(pts), RESUME.replace(steps=10))
        assert np.all(np.isfinite(res.history))
        assert np.isfinite(float(res.udf(jnp.zeros(3))))


def test_far_queries_teach_the_field_free_space():
    """With far_fraction = 0 (the paper) the field is unconstrained far from the points."""
    cloud = PointCloud(sphere_points(1500))
    near = fit_udf(cloud, TINY)
    far = fit_udf(cloud, TINY.replace(far_fraction=0.25))
    box = lambda r: udf_accuracy(r.udf, r.training_points, n_queries=3000)["uniform_box"]["all"]["mean"]
    assert box(far) < 0.5 * box(near)


@pytest.mark.slow  # ~40 s of CPU: the default network, 128³ grid and 4·10⁵ safety queries
def test_vger_fit_sensor_filter_flag_and_its_summary(tmp_path, capsys):
    """--sensor-filter always filters a cloud without NaN rows; the summary then reports the
    safety against the kept points beside the given ones."""
    from vger_jax.cli import main
    from vger_jax.cloud import save_cloud

    v = np.random.default_rng(0).normal(size=(400, 3))
    pts = np.concatenate([0.5 * v / np.linalg.norm(v, axis=1, keepdims=True), [[0.0, 0.0, 0.0]]])  # + a stray point
    cloud = tmp_path / "c.ply"
    save_cloud(cloud, PointCloud(pts.astype(np.float32)))
    out = tmp_path / "run"
    flags = ["--steps", "2", "--n-points", "300", "--sensor-filter", "always"]
    assert main(["fit", str(cloud), "--out", str(out), *flags]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    prep = metrics["report"]["preprocessing"]
    assert metrics["config"]["outlier_when"] == "always" and prep["sparse_filter"] and not prep["nonfinite_rows"]
    assert prep["n_sparse_dropped"] >= 1 and metrics["report"]["safety_kept"]["n_reference_points"] < 401
    assert "Against the kept points" in capsys.readouterr().out
