"""Safety metrics (false/missed obstacles) on constructed fields, and the distance-grid far field."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from vger_jax.cloud import PointCloud
from vger_jax.udf import UDF, UDFConfig, UDFFormatError, fit_udf, init_udf
from vger_jax.udf.grid import (
    blend_with_grid,
    corner_lower_bound,
    distance_grid,
    grid_axis,
    grid_error_bound,
    grid_spacing,
    trilinear,
)
from vger_jax.udf.safety import SafetyThresholds, field_safety, safety_markers, safety_summary, udf_safety

SMALL = SafetyThresholds(n_box=20_000, n_near=20_000)
TINY_Q = SafetyThresholds(n_box=2000, n_near=2000)
RADIUS = 0.8  # sphere of the constructed fields, normalised units


def sphere_cloud(n, radius=RADIUS, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def sphere_distance(x):
    return jnp.abs(jnp.linalg.norm(x, axis=-1) - RADIUS)


def exact_sphere_np(x):
    return np.abs(np.linalg.norm(x, axis=-1) - RADIUS)


def _report(field, **kw):
    return field_safety(field, sphere_cloud(20_000), center=np.zeros(3), scale=1.0, thresholds=SMALL, **kw)


def test_exact_field_has_no_false_and_no_missed_obstacles():
    for truth in (None, exact_sphere_np):
        rep = _report(sphere_distance, true_distance=truth)
        assert rep.n_false == 0 and rep.n_phantom == 0 and rep.n_missed == 0
        assert rep.meets()
        if truth is None:  # the cloud is on the sphere: its distance >= the sphere's, by at most a gap's radius
            assert rep.worst_over_read < 1e-6 and rep.worst_under_read < 0.04  # 20 000 points: spacing ~0.02
        else:
            assert max(rep.worst_over_read, rep.worst_under_read) < 1e-5  # float32 field vs float64 truth


def test_a_constructed_phantom_is_counted_and_located():
    centre = jnp.asarray([0.0, 0.0, 0.0])  # the sphere's centre: d = 0.8 there

    def phantom(x):
        inside = jnp.linalg.norm(x - centre, axis=-1) < 0.3
        return jnp.where(inside, 0.001, sphere_distance(x))

    rep = _report(phantom, true_distance=exact_sphere_np)
    volume_share = (4 / 3 * math.pi * 0.3**3) / 8.0  # of the [-1, 1]³ box
    n_expected = volume_share * SMALL.n_box
    assert abs(rep.n_phantom - n_expected) < 5 * math.sqrt(n_expected)  # binomial, 5 sigma
    assert rep.n_false == rep.n_phantom  # every false obstacle here is a phantom
    assert rep.false_obstacle_rate > 0.01 and not rep.meets()
    assert rep.n_missed == 0
    assert np.linalg.norm(rep.worst_under_read_at) < 0.3
    assert rep.worst_under_read == pytest.approx(rep.worst_under_read_d - 0.001, abs=1e-6)
    marks = safety_markers(rep)
    assert marks["false"].shape == (rep.n_false, 3) and np.all(np.linalg.norm(marks["false"], axis=1) < 0.3)


def test_a_constructed_over_read_is_a_missed_obstacle():
    def blind_top(x):  # reads 5 cm too much on the upper half
        return sphere_distance(x) + jnp.where(x[..., 2] > 0, 0.05, 0.0)

    rep = _report(blind_top)
    assert rep.missed_obstacle_rate == pytest.approx(0.5, abs=0.03)
    assert rep.n_false == 0 and rep.worst_over_read == pytest.approx(0.05, abs=0.01)
    assert rep.worst_over_read_at[2] > 0 and not rep.meets()


def test_report_serialises_and_summarises():
    rep = _report(lambda x: sphere_distance(x) * 0.4)  # under-reads everywhere: all false
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["false_obstacle_rate"] == 1.0 and d["meets_targets"] is False
    assert d["thresholds"]["n_box"] == SMALL.n_box
    text = safety_summary(rep)
    assert "100.00 %" in text and "MISSES" in text


def test_udf_safety_uses_world_units_and_drops_nan_rows():
    cfg = UDFConfig(width=16, hidden_layers=1)
    udf = init_udf(jax.random.key(0), cfg)
    udf = UDF(params=udf.params, center=jnp.asarray([1.0, 2.0, 3.0]), scale=jnp.asarray(2.0), config=cfg)
    pts = np.concatenate([np.asarray([1.0, 2.0, 3.0]) + 2.0 * sphere_cloud(3000), [[np.nan, 0.0, 0.0]]])
    rep = udf_safety(udf, pts, thresholds=TINY_Q)
    assert rep.n_reference_points == 3000 and rep.scale == 2.0
    assert np.all(np.abs(np.asarray(rep.worst_under_read_at) - [1.0, 2.0, 3.0]) <= 2.0 + 1e-6)


# ------------------------------------------------------------------ the distance grid


def test_distance_grid_exact_near_and_an_upper_bound_far():
    pts = sphere_cloud(3000, radius=0.5, seed=1)
    g, hw = 24, 1.1
    grid = distance_grid(pts, g, hw, exact_radius=0.15)
    ax = grid_axis(g, hw)
    nodes = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    ref = cKDTree(pts).query(nodes)[0]  # float64 reference
    flat = grid.reshape(-1).astype(np.float64)
    near = ref <= 0.15
    np.testing.assert_allclose(flat[near], ref[near], atol=1e-6)  # float32 rounding
    h = grid_spacing(g, hw)
    assert np.all(flat >= ref - 1e-6) and np.all(flat <= ref + h * (1 + math.sqrt(3) / 2) + 1e-6)


def test_trilinear_is_exact_for_affine_fields_and_continues_outside():
    g, hw = 9, 1.0
    ax = grid_axis(g, hw)
    X, Y, Z = np.meshgrid(ax, ax, ax, indexing="ij")
    grid = jnp.asarray(2 + 0.3 * X - 0.2 * Y + 0.1 * Z, jnp.float32)
    q = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    expect = 2 + 0.3 * q[:, 0] - 0.2 * q[:, 1] + 0.1 * q[:, 2]
    interp = jax.jit(trilinear, static_argnums=1)
    np.testing.assert_allclose(np.asarray(interp(grid, hw, jnp.asarray(q, jnp.float32))), expect, atol=1e-5)
    out = jnp.asarray([[3.0, 0.0, 0.0]])  # 2 outside the box along +x
    assert float(interp(grid, hw, out)[0]) == pytest.approx(2 + 0.3 + 2.0, abs=1e-5)


def _grid_udf(pts, g=32, hw=1.1, **cfg):
    config = UDFConfig(width=32, hidden_layers=2, far_field="grid", grid_resolution=g, grid_half_width=hw, **cfg)
    base = init_udf(jax.random.key(3), config)  # an untrained network: the guard must hold anyway
    grid = jnp.asarray(distance_grid(pts, g, hw, exact_radius=10.0))
    return UDF(params=base.params, center=base.center, scale=base.scale, config=config, grid=grid)


def test_guarded_blend_stays_within_its_bounds_of_the_truth_whatever_the_network():
    pts = sphere_cloud(2000, radius=0.6, seed=2)
    udf = _grid_udf(pts, g=24)
    q = np.random.default_rng(1).uniform(-1.1, 1.1, (8000, 3))
    f = np.asarray(jax.jit(udf.normalized)(jnp.asarray(q, jnp.float32)), np.float64)
    d = cKDTree(pts).query(q)[0]
    delta = grid_error_bound(24, 1.1)
    assert np.max(d - f) <= 2 * delta + 1e-5 and np.max(f - d) <= delta + 1e-5
    far = d > udf.config.blend_outer + delta  # beyond the blend the grid alone answers
    g = np.asarray(jax.jit(trilinear, static_argnums=1)(udf.grid, 1.1, jnp.asarray(q[far], jnp.float32)))
    np.testing.assert_allclose(f[far], g, atol=1e-6)
    assert np.max(np.abs(g - d[far])) <= delta + 1e-5


def _tilted_plane_cloud(n=20000, seed=0):
    u = np.random.default_rng(seed).uniform(-0.8, 0.8, (n, 2))
    return np.c_[u, 0.1 * u[:, 0] - 0.05 * u[:, 1] + 0.2]


def test_corner_lower_bound_is_a_lower_bound_exact_at_the_nodes_and_tighter_than_g_minus_delta():
    pts = _tilted_plane_cloud()
    g, hw = 32, 1.1
    grid = jnp.asarray(distance_grid(pts, g, hw, exact_radius=10.0))
    q = np.random.default_rng(1).uniform(-1.3, 1.3, (20000, 3))  # some outside the grid's box
    d = cKDTree(pts).query(q)[0]  # float64 reference
    qj = jnp.asarray(q, jnp.float32)
    low = np.asarray(jax.jit(corner_lower_bound, static_argnums=1)(grid, hw, qj), np.float64)
    interp = np.asarray(jax.jit(trilinear, static_argnums=1)(grid, hw, qj), np.float64)
    assert np.all(low <= d + 1e-5)  # float32 grid and arithmetic
    delta = grid_error_bound(g, hw)
    inside = np.all(np.abs(q) <= hw, axis=1)
    # next to a plane the corners' cones are much closer to d than g − δ (which is δ = 0.061 under)
    assert np.mean((d - low)[inside]) < 0.3 * np.mean((d - (interp - delta))[inside])
    ax = grid_axis(g, hw)
    nodes = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)[::97]
    at_nodes = corner_lower_bound(grid, hw, jnp.asarray(nodes, jnp.float32))
    np.testing.assert_allclose(np.asarray(at_nodes), np.asarray(grid).reshape(-1)[::97], atol=1e-5)


@pytest.mark.parametrize("guard_lower", ["corners", "interpolated"])
def test_guard_lower_clip_bounds_the_worst_network_and_corners_leave_no_false_obstacle(guard_lower):
    """A network that reads 0 everywhere (the worst under-read) is lifted to the guard's lower
    clip: g − δ lets it make false obstacles (f < d/2 at d >= 0.05) next to a plane, the
    corners' cones do not."""
    pts = _tilted_plane_cloud()
    g, hw = 32, 1.1
    grid = jnp.asarray(distance_grid(pts, g, hw, exact_radius=10.0))
    q = np.random.default_rng(2).uniform(-1.1, 1.1, (20000, 3))
    d = cKDTree(pts).query(q)[0]
    kw = dict(half_width=hw, inner=0.04, outer=0.08, guard=True, guard_lower=guard_lower)
    f = np.asarray(blend_with_grid(jnp.zeros(len(q)), jnp.asarray(q, jnp.float32), grid, **kw), np.float64)
    delta = grid_error_bound(g, hw)
    assert np.min(f - d) >= -2 * delta - 1e-5
    n_false = int(((d >= 0.05) & (f < d / 2)).sum())
    if guard_lower == "corners":
        assert n_false == 0
    else:
        assert n_false > 20  # 97 with this cloud: the reason for the corners


def test_blend_rejects_an_unknown_guard_lower():
    with pytest.raises(ValueError, match="guard_lower"):
        blend_with_grid(
            jnp.zeros(2),
            jnp.zeros((2, 3)),
            jnp.zeros((4, 4, 4)),
            half_width=1.0,
            inner=0.04,
            outer=0.08,
            guard=True,
            guard_lower="cones",
        )


def test_udf_saved_before_grid_guard_lower_existed_reads_as_it_was_fitted(tmp_path):
    pts = sphere_cloud(2000, radius=0.6, seed=2)
    udf = _grid_udf(pts, g=16)
    assert udf.config.grid_guard_lower == "interpolated"  # the default: the guard as it was
    folder = udf.save(tmp_path / "old")
    meta = json.loads((folder / "udf.json").read_text())
    del meta["config"]["grid_guard_lower"]  # as a folder written before the field existed
    (folder / "udf.json").write_text(json.dumps(meta))
    loaded = UDF.load(folder)
    assert loaded.config.grid_guard_lower == "interpolated"
    x = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (256, 3)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(loaded(x)), np.asarray(udf(x)))
    zero = dataclasses.replace(udf, params=jax.tree.map(jnp.zeros_like, udf.params))  # reads 0: the worst under-read
    corners = dataclasses.replace(zero, config=dataclasses.replace(udf.config, grid_guard_lower="corners"))
    near = jnp.asarray(pts[:512] * 1.05, jnp.float32)  # 0.03 off the sphere: the network answers there
    f_c, f_i = np.asarray(corners(near)), np.asarray(zero(near))
    assert np.all(f_c >= f_i - 1e-6) and np.mean(f_c - f_i) > 1e-3  # the config's lower clip is the one used
    with pytest.raises(ValueError, match="grid_guard_lower"):
        UDFConfig(grid_guard_lower="cones")  # pyright: ignore[reportArgumentType]


def test_guard_lower_by_views_is_settled_by_the_cloud():
    # quick's "by_views": the corners' bound on an organised scan of several views, g - delta
    # on one view, on an unorganised cloud and without a cloud (init_udf); fit_udf settles it.
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig, blend_for_config, fit_udf, init_udf

    quick = UDFConfig.quick()
    assert quick.grid_guard_lower == "by_views"
    grid = np.random.default_rng(0).uniform(-1.0, 1.0, (2, 6, 8, 3))
    two = PointCloud(points=grid.reshape(-1, 3), grid=(6, 8))
    one = PointCloud(points=grid[0].reshape(-1, 3), grid=(6, 8))
    flat = PointCloud(points=grid.reshape(-1, 3))
    settled = [quick.resolved_for(c).grid_guard_lower for c in (two, one, flat, None)]
    assert settled == ["corners", "interpolated", "interpolated", "interpolated"]
    assert UDFConfig.quick(grid_guard_lower="interpolated").resolved_for(two).grid_guard_lower == "interpolated"
    assert init_udf(jax.random.key(0), quick).config.grid_guard_lower == "interpolated"
    with pytest.raises(ValueError, match="resolved_for"):
        blend_for_config(jnp.zeros(2), jnp.zeros((2, 3)), jnp.zeros((4, 4, 4)), quick)
    cfg = UDFConfig.quick(n_points=200, surface_batch=50, epochs_per_lr=1, steps_per_chunk=2, grid_resolution=16)
    res = fit_udf(two, cfg, safety=None)
    assert res.udf.config.grid_guard_lower == "corners" and res.report["grid_guard_lower"] == "corners"


def test_blended_udf_has_finite_gradients_on_and_off_the_surface():
    pts = sphere_cloud(2000, radius=0.6, seed=4)
    udf = _grid_udf(pts, g=16)
    x = jnp.asarray(np.concatenate([pts[:64], [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.6, 0.0, 0.0]]]), jnp.float32)
    gx = jax.jit(jax.vmap(jax.grad(lambda u, p: u(p), argnums=1), in_axes=(None, 0)))(udf, x)
    assert bool(jnp.all(jnp.isfinite(gx)))
    gp = jax.jit(jax.grad(lambda u: u(x).sum()))(udf)
    assert all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree.leaves(gp.params))
    assert float(jnp.abs(gp.grid).max()) == 0.0  # the grid is data: its gradient is stopped


def test_blend_with_grid_reads_the_network_near_the_surface():
    grid = jnp.zeros((4, 4, 4))  # g = 0: every point counts as on the surface
    xn = jnp.zeros((5, 3))
    f = jnp.linspace(-0.01, 0.01, 5)
    out = blend_with_grid(f, xn, grid, half_width=1.0, inner=0.04, outer=0.08, guard=False)
    np.testing.assert_allclose(np.asarray(out), np.asarray(f))


def test_grid_udf_save_load_round_trip_and_refuses_an_altered_grid(tmp_path):
    pts = sphere_cloud(1000, radius=0.6, seed=5)
    udf = _grid_udf(pts, g=12)
    d = udf.save(tmp_path / "u")
    loaded = UDF.load(d)
    np.testing.assert_array_equal(np.asarray(loaded.grid), np.asarray(udf.grid))
    assert loaded.config == udf.config
    x = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (64, 3)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(loaded(x)), np.asarray(udf(x)))
    (d / "udf_grid.npz").write_bytes(b"altered")
    with pytest.raises(UDFFormatError, match="udf_grid.npz"):
        UDF.load(d)


def test_folder_without_a_grid_loads_as_a_plain_siren(tmp_path):
    udf = init_udf(jax.random.key(0), UDFConfig(width=16, hidden_layers=1))
    loaded = UDF.load(udf.save(tmp_path / "plain"))
    assert loaded.grid is None and not (tmp_path / "plain" / "udf_grid.npz").exists()


# ------------------------------------------------------------------ a fit


def test_grid_fit_reports_safety_against_the_full_cloud():
    pts = (sphere_cloud(6000, radius=0.6, seed=6) + [0.2, -0.1, 0.3]).astype(np.float32)
    cfg = UDFConfig(
        n_points=800,
        surface_batch=400,
        width=32,
        hidden_layers=2,
        steps=60,
        steps_per_chunk=30,
        far_field="grid",
        grid_resolution=48,
        targets="cloud",
    )
    res = fit_udf(PointCloud(pts), cfg, safety=SafetyThresholds(n_box=5000, n_near=5000))
    assert res.safety.n_reference_points == 6000 and res.report["n_points"] == 800
    assert res.report["safety"]["n_reference_points"] == 6000
    assert res.udf.grid.shape == (48, 48, 48)
    # Far from the surface the grid answers: no phantom whatever 60 steps taught the network.
    assert res.safety.n_phantom == 0


def test_sparse_point_filter_drops_isolated_points_and_keeps_a_surface():
    from vger_jax.udf.outliers import sparse_point_mask

    u = np.linspace(0, 1, 40)
    plane = np.stack(np.meshgrid(u, u, [0.0], indexing="ij"), -1).reshape(-1, 3)  # spacing 1/39
    rng = np.random.default_rng(0)
    flying = np.concatenate([rng.uniform(0, 1, (30, 2)), rng.uniform(0.2, 0.8, (30, 1))], 1)  # in free space
    keep = sparse_point_mask(np.concatenate([plane, flying]), factor=3.0, min_neighbors=3)
    assert keep[: len(plane)].all() and not keep[len(plane) :].any()


@pytest.mark.slow
def test_tiny_grid_fit_meets_the_targets_on_a_sphere():
    pts = sphere_cloud(20_000, radius=0.6, seed=7).astype(np.float32)
    cfg = UDFConfig.quick(
        n_points=1500,
        surface_batch=750,
        width=64,
        steps=600,
        grid_resolution=96,
        learning_rates=(1e-3, 3e-4, 1e-4, 5e-5),
    )
    res = fit_udf(PointCloud(pts), cfg, safety=SafetyThresholds(n_box=20_000, n_near=20_000))
    assert res.safety.meets(), safety_summary(res.safety)


def test_a_signed_truth_leaves_out_queries_inside_solids():
    def phantom_at_centre(x):  # inside the ball: no robot is there
        return jnp.where(jnp.linalg.norm(x, axis=-1) < 0.3, 0.001, sphere_distance(x))

    signed_ball = lambda x: np.linalg.norm(x, axis=-1) - RADIUS  # < 0 inside
    rep = _report(phantom_at_centre, true_distance=signed_ball)
    assert rep.n_phantom == 0 and rep.n_false == 0
    inside_share = (4 / 3 * math.pi * RADIUS**3) / 8.0
    assert rep.n_false_candidates < (1 - inside_share + 0.02) * SMALL.n_box


# ------------------------------------------------------------------ analytic references of each metric


def test_false_obstacle_rate_is_the_analytic_share_of_an_under_reading_half():
    def half_low(x):  # reads d/3 (< d/2) where x > 0, the truth elsewhere
        return jnp.where(x[..., 0] > 0, sphere_distance(x) / 3.0, sphere_distance(x))

    rep = _report(half_low, true_distance=exact_sphere_np)
    # The candidates (d >= 0.05) are symmetric in x: half of them read low. Binomial, 5 sigma.
    n = rep.n_false_candidates
    assert abs(rep.n_false - n / 2) < 5 * math.sqrt(n / 4)
    assert rep.n_missed == 0
    # Worst under-read: d − d/3 at the farthest query with x > 0, which lies toward a corner
    # (d <= |(1, 1, 1)| − 0.8 = 0.932; 20 000 uniform queries come within 0.1 of it).
    assert rep.worst_under_read == pytest.approx(2 / 3 * rep.worst_under_read_d, abs=1e-5)
    assert rep.worst_under_read_at[0] > 0 and 0.83 < rep.worst_under_read_d <= math.sqrt(3) - RADIUS
    # Phantoms need f < 0.02 with d >= 0.1: f = d/3 >= 0.033 there, so none.
    assert rep.n_phantom == 0


def _box_distance(x, half=0.5):
    q = np.abs(x) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)


def test_missed_obstacle_rate_is_the_analytic_share_of_an_over_read_box_face():
    half = 0.5
    rng = np.random.default_rng(3)
    faces = []
    for axis in range(3):  # the cube's surface, uniform: equal points on each of the six faces
        for sign in (-1.0, 1.0):
            p = rng.uniform(-half, half, (4000, 3))
            p[:, axis] = sign * half
            faces.append(p)
    cloud = np.concatenate(faces)

    def box_udf(x):
        q = jnp.abs(x) - half
        return jnp.abs(jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1) + jnp.minimum(jnp.max(q, axis=-1), 0.0))

    def top_face_blind(x):  # 0.05 too much where +z is the nearest face's side
        top = (x[..., 2] > jnp.abs(x[..., 0])) & (x[..., 2] > jnp.abs(x[..., 1]))
        return box_udf(x) + jnp.where(top, 0.05, 0.0)

    truth = lambda x: np.abs(_box_distance(x, half))
    rep = field_safety(top_face_blind, cloud, center=np.zeros(3), scale=1.0, thresholds=SMALL, true_distance=truth)
    # Near queries are drawn around the six faces equally: a sixth of the candidates see the
    # over-read (queries within σ <= 0.02 of an edge may fall on the neighbour's side: 3 %).
    assert rep.missed_obstacle_rate == pytest.approx(1 / 6, abs=0.03)
    assert rep.worst_over_read == pytest.approx(0.05, abs=1e-5)
    assert rep.worst_over_read_at[2] > 0 and rep.n_false == 0
    exact = field_safety(box_udf, cloud, center=np.zeros(3), scale=1.0, thresholds=SMALL, true_distance=truth)
    assert exact.n_missed == 0 and exact.n_false == 0 and exact.meets()


def test_a_fit_of_an_organised_cloud_filters_it_and_reports_both_truths():
    i = np.arange(6000) + 0.5  # a Fibonacci sphere: even spacing, as a depth scan's surface has
    polar, azimuth = np.arccos(1 - 2 * i / 6000), math.pi * (1 + 5**0.5) * i
    pts = (0.6 * np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)).astype(
        np.float32
    )
    stray = np.asarray([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1], [0.0, 0.9, 0.9]], np.float32)  # isolated, in free space
    nan_row = np.full((1, 3), np.nan, np.float32)  # a no-return pixel: the cloud is an organised scan
    cfg = UDFConfig.quick(n_points=800, surface_batch=400, width=32, hidden_layers=2, steps=10, grid_resolution=32)
    res = fit_udf(PointCloud(np.concatenate([pts, stray, nan_row])), cfg, safety=SafetyThresholds(2000, 2000))
    prep = res.report["preprocessing"]
    assert prep["nonfinite_rows"] and prep["sparse_filter"] and prep["n_sparse_dropped"] == 3
    assert res.safety.n_reference_points == 6003 and res.safety_kept.n_reference_points == 6000
    assert res.report["safety_kept"]["n_reference_points"] == 6000
    # The same points without the NaN row: not an organised scan, nothing is filtered.
    from vger_jax.udf.train import prepare_points

    plain = prepare_points(PointCloud(np.concatenate([pts, stray])), cfg)
    assert not plain.report["preprocessing"]["sparse_filter"] and len(plain.full) == len(plain.given) == 6003
