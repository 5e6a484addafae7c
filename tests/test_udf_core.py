"""SIREN initialisation, exact targets, the loss, sampling determinism."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from vger_jax.udf import UDFConfig, init_siren, nearest_distance_brute
from vger_jax.udf.config import lr_at
from vger_jax.udf.sampling import sample_chunk
from vger_jax.udf.siren import Siren
from vger_jax.udf.targets import KDTreeTargets
from vger_jax.udf.train import init_state, make_lr_schedule, udf_loss

SMALL_D_ATOL = 1e-6  # float32 targets vs float64 cKDTree for d < 0.005 (≈ 2 ulp at |q| ~ 1)


def test_reference_init_has_nonzero_biases_and_is_not_odd():
    # The raw network (linear read-out): the default |·| read-out would hide oddness.
    module, params = init_siren(jax.random.key(0), output="linear")
    for name in ("sine_0", "sine_1", "sine_2", "readout"):
        assert float(jnp.abs(params[name]["bias"]).max()) > 0, name
    assert float(jnp.abs(params["sine_0"]["kernel"]).max()) <= 1 / 3 + 1e-7
    assert float(jnp.abs(params["sine_1"]["kernel"]).max()) <= np.sqrt(6 / 256) / 25 + 1e-7
    x = jax.random.uniform(jax.random.key(1), (512, 3), minval=-1, maxval=1)
    f = lambda p, x: module.apply({"params": p}, x)
    odd_residual = float(jnp.abs(f(params, x) + f(params, -x)).mean())
    # The trap: flax's default zero biases make every sine layer odd, so f(-x) = -f(x).
    zero_bias = jax.tree_util.tree_map_with_path(
        lambda path, a: jnp.zeros_like(a) if path[-1].key == "bias" else a, params
    )
    zero_bias_residual = float(jnp.abs(f(zero_bias, x) + f(zero_bias, -x)).max())
    assert zero_bias_residual < 1e-6
    assert odd_residual > 100 * zero_bias_residual + 1e-3


@pytest.mark.parametrize("backend", ["brute", "kdtree"])
def test_exact_targets_match_ckdtree_float64_at_small_distances(backend, rng):
    pts = rng.uniform(-1, 1, (4000, 3)).astype(np.float32)
    q = (pts[:3000] + rng.normal(0, 0.0015, (3000, 3))).astype(np.float32)
    ref, _ = cKDTree(pts.astype(np.float64)).query(q.astype(np.float64))
    assert (ref < 0.005).mean() > 0.8
    got = (
        np.asarray(nearest_distance_brute(jnp.asarray(q), jnp.asarray(pts), block=256))
        if backend == "brute"
        else KDTreeTargets(pts)(q)
    )
    small = ref < 0.005
    np.testing.assert_allclose(got[small], ref[small], atol=SMALL_D_ATOL, rtol=0)


def test_expanded_distance_formula_fails_where_direct_differences_do_not(rng):
    """Why targets.py never uses |q|² − 2q·p + |p|² (PAPER_NOTES §5)."""
    pts = rng.uniform(-1, 1, (2000, 3)).astype(np.float32)
    q = (pts[:500] + rng.normal(0, 0.0003, (500, 3))).astype(np.float32)  # d ~ 5e-4
    ref, _ = cKDTree(pts.astype(np.float64)).query(q.astype(np.float64))
    d2 = (q * q).sum(1)[:, None] - 2 * q @ pts.T + (pts * pts).sum(1)[None, :]
    expanded = np.sqrt(np.maximum(d2.min(1), 0))
    rel_expanded = np.percentile(np.abs(expanded - ref) / ref, 90)
    direct = np.asarray(nearest_distance_brute(jnp.asarray(q), jnp.asarray(pts)))
    rel_direct = np.percentile(np.abs(direct - ref) / ref, 90)
    assert rel_expanded > 0.1 and rel_direct < 1e-5


def test_brute_targets_handle_non_multiple_blocks_and_batch_shapes(rng):
    pts = rng.normal(size=(300, 3)).astype(np.float32)
    q = rng.normal(size=(7, 11, 3)).astype(np.float32)
    got = np.asarray(nearest_distance_brute(jnp.asarray(q), jnp.asarray(pts), block=16))
    ref, _ = cKDTree(pts).query(q.reshape(-1, 3))
    np.testing.assert_allclose(got.reshape(-1), ref, rtol=1e-5)
    assert got.shape == (7, 11)


def test_two_stage_brute_min_is_bit_equal_to_one_min_over_all_points(rng):
    """The min over rows of POINT_BLOCK points then over the rows (what the GPU compiles fast)
    gives the same float32 bits as one min over every point, for N below, at and above a
    multiple of the row length."""
    from vger_jax.udf.targets import brute_targets

    q = jnp.asarray(rng.uniform(-1.2, 1.2, (700, 3)).astype(np.float32))
    for n in (100, 256, 257, 1000):
        pts = jnp.asarray(rng.normal(size=(n, 3)).astype(np.float32))
        one = np.asarray(brute_targets(q, pts, block=128, point_block=None))
        two = np.asarray(brute_targets(q, pts, block=128, point_block=64))
        assert np.array_equal(one, two), n
        ref, _ = cKDTree(np.asarray(pts, np.float64)).query(np.asarray(q, np.float64))
        np.testing.assert_allclose(two, ref, rtol=1e-5)


def test_padded_target_points_leave_the_nearest_distance_unchanged(rng):
    from vger_jax.udf.targets import pad_target_points

    pts = rng.normal(size=(1000, 3)).astype(np.float32)
    padded = pad_target_points(pts, bucket=4096)
    assert padded.shape == (4096, 3) and np.array_equal(padded[:1000], pts)
    assert pad_target_points(padded, bucket=4096) is padded  # already a multiple: as is
    q = rng.normal(size=(500, 3)).astype(np.float32)
    got = np.asarray(nearest_distance_brute(jnp.asarray(q), jnp.asarray(padded)))
    np.testing.assert_array_equal(got, np.asarray(nearest_distance_brute(jnp.asarray(q), jnp.asarray(pts))))
    with pytest.raises(ValueError, match="non-empty"):
        pad_target_points(np.zeros((0, 3)))


def test_loss_gradients_are_finite_including_queries_on_the_surface(rng):
    cfg = UDFConfig(width=32, n_points=200, surface_batch=100)
    module = Siren(cfg.hidden_layers, cfg.width, cfg.omega0)
    state = init_state(cfg)
    pts = jnp.asarray(rng.uniform(-1, 1, (100, 3)), jnp.float32)
    queries = pts.at[:10].set(pts[:10])  # exactly on the surface: d = 0
    targets = jnp.asarray(KDTreeTargets(np.asarray(pts))(np.asarray(queries)))
    assert float(targets[:10].max()) == 0.0
    grads, losses = jax.grad(udf_loss, has_aux=True)(state.params, module, cfg, pts, queries, targets)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    assert bool(jnp.all(jnp.isfinite(losses)))


def test_loss_matches_its_definition(rng):
    cfg = UDFConfig(width=16, hidden_layers=2, n_points=64, surface_batch=32)
    module = Siren(cfg.hidden_layers, cfg.width, cfg.omega0)
    params = init_state(cfg).params
    s = jnp.asarray(rng.uniform(-1, 1, (32, 3)), jnp.float32)
    q = s + 0.01
    t = jnp.asarray(rng.uniform(0, 0.1, 32), jnp.float32)
    loss, parts = udf_loss(params, module, cfg, s, q, t)
    f = lambda x: module.apply({"params": params}, x)
    g = jax.vmap(jax.grad(f))(q)
    fit = jnp.mean((f(q) - t) ** 2)
    surf = jnp.mean(jnp.abs(f(s)))
    eik = jnp.mean((jnp.linalg.norm(g, axis=-1) - 1) ** 2)
    np.testing.assert_allclose(np.asarray(parts), [fit + 0.5 * surf + 0.1 * eik, fit, surf, eik], rtol=1e-5)


def test_sampling_is_a_pure_function_of_seed_and_step(rng):
    cfg = UDFConfig(n_points=100, surface_batch=50, seed=3)
    pts = jnp.asarray(rng.uniform(-1, 1, (100, 3)), jnp.float32)
    a = sample_chunk(pts, cfg, jnp.asarray(0), 6)
    b = sample_chunk(pts, cfg, jnp.asarray(4), 2)
    np.testing.assert_array_equal(np.asarray(a.queries[4:]), np.asarray(b.queries))
    # one epoch = 2 steps visits every point exactly once
    epoch = np.concatenate([np.asarray(a.surface[0]), np.asarray(a.surface[1])])
    assert len(np.unique(epoch, axis=0)) == 100
    sigma = np.linalg.norm(np.asarray(a.queries - a.surface), axis=-1)
    assert sigma.max() < 0.1 * 6 and sigma.min() > 0


def test_paper_schedule_and_step_counts():
    cfg = UDFConfig()
    assert cfg.steps_per_epoch == 2 and cfg.total_steps == 16_000
    assert cfg.lr_boundaries == (4000, 8000, 12_000)
    assert [lr_at(cfg, s) for s in (0, 3999, 4000, 8000, 15_999)] == [3e-4, 3e-4, 1e-4, 5e-5, 1e-5]
    schedule = make_lr_schedule(cfg)  # the optax schedule agrees with the host mirror
    for step in (0, 3999, 4000, 7999, 8000, 12_000, 15_999):
        np.testing.assert_allclose(float(schedule(step)), lr_at(cfg, step), rtol=1e-6)
    assert UDFConfig(steps=100).lr_boundaries == (25, 50, 75)


@pytest.mark.parametrize(
    "bad",
    [
        dict(sigma_min=0.2, sigma_max=0.1),
        dict(width=0),
        dict(steps=0),
        dict(learning_rates=()),
        dict(confidence_threshold=1.0, confidence_percentile=50),
    ],
)
def test_invalid_config_is_refused_with_the_reason(bad):
    with pytest.raises(ValueError, match="invalid UDFConfig"):
        UDFConfig(**bad)


def test_config_round_trips_through_dict():
    cfg = UDFConfig.quick(seed=7)
    assert UDFConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown UDF preset"):
        UDFConfig.preset("fast")
