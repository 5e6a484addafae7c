"""The flying-pixel filter on an organised depth grid (vger_jax.cloud.flying), and the pixel grid
that carries it (PointCloud.grid, prepare_cloud)."""

from __future__ import annotations

import numpy as np
import pytest

from vger_jax.cloud import CloudError, PointCloud, flying_pixel_grid_mask, flying_pixel_mask, prepare_cloud
from vger_jax.cloud.flying import depth_level_step, pixel_footprint, plane_smoothed_grid, plane_smoothing_support

FOCAL = 50.0  # px: a pixel footprint of 2 cm at 1 m
NEAR, FAR = 1.0, 1.5  # m: the two walls of the step edge (a jump of 25 footprints)
SAFE_T = 0.15  # a flying pixel kept must lie within this share of the jump of one side
NOISE = 0.01  # m, depth noise std of the smoothing tests (half a footprint at 1 m)
SMOOTH_GAIN = 3.0  # a 5 x 5 plane fit cuts the noise by about sqrt(25) = 5; asked: at least this


def _step_edge(rng, height=40, width=60, views=1):
    """(V, H, W, 3) points of a pinhole camera at the origin looking along +z at a near wall
    (left half) and a far wall (right half); the near side's last column reads a depth
    interpolated between the walls at random pixels. Returns (grid, flying (V, H, W), t)."""
    v, u = np.mgrid[0:height, 0:width]
    x, y = (u - width / 2 + 0.5) / FOCAL, (v - height / 2 + 0.5) / FOCAL
    depth = np.where(u < width // 2, NEAR, FAR)
    grids, flyings, ts = [], [], []
    for _ in range(views):
        flying = (u == width // 2 - 1) & (rng.random((height, width)) < 0.5)
        t = rng.random((height, width))
        z = np.where(flying, NEAR + t * (FAR - NEAR), depth)
        grids.append(np.stack([x * z, y * z, z], axis=-1))
        flyings.append(flying)
        ts.append(t)
    return np.stack(grids), np.stack(flyings), np.stack(ts)


def test_step_edge_drops_the_flying_pixels_and_keeps_the_edge(rng):
    grid, flying, t = _step_edge(rng, views=2)
    keep = flying_pixel_grid_mask(grid, factor=3.0, min_support=3)
    assert keep.shape == flying.shape
    kept_flying = keep & flying
    # Any flying pixel kept lies next to one of the walls (harmless); those in between go.
    assert np.all((t[kept_flying] < SAFE_T) | (t[kept_flying] > 1 - SAFE_T))
    assert (~keep & flying).sum() >= 0.7 * flying.sum()
    # Every real pixel stays: the near wall's edge column, the far wall's first column, the
    # border; except that an edge pixel in the image's top or bottom row has 5 neighbours, 2 on
    # its wall, and goes when its one neighbour along the edge is flying.
    inner = np.ones(flying.shape, bool)
    inner[:, [0, -1]] = False
    assert keep[~flying & inner].all()
    assert keep[~flying].sum() >= (~flying).sum() - 2 * len(flying)


def _grazing_floor(height=40, width=60, tilt_deg=80.0, focal=400.0):
    """(H, W, 3) points of a pinhole camera at the origin (looking along +z, a narrow ``focal``)
    at a plane through (0, 0, 1) turned ``tilt_deg`` about the image's y axis: along each image
    row the pixels are stretched to several footprints, down each column they are one apart."""
    v, u = np.mgrid[0:height, 0:width]
    x, y = (u - width / 2 + 0.5) / focal, (v - height / 2 + 0.5) / focal
    c, s = np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))
    z = c / (c - s * x)  # the ray (x, y, 1) z meets the plane n.p = -c, n = (s, 0, -c)
    return np.stack([x * z, y * z, z], axis=-1)


def test_ramps_keep_a_grazing_surface_and_still_drop_the_flying_pixels(rng):
    floor = _grazing_floor()
    along = np.linalg.norm(np.diff(floor, axis=1), axis=-1)[:-1]
    down = np.linalg.norm(np.diff(floor, axis=0), axis=-1)[:, :-1]
    assert (along > 3.0 * down).all()  # stretched along rows beyond the support radius
    # This noise-free plane's depth is constant down each column, one "depth level" a column,
    # spaced as a disparity sensor's (its inverse depth is affine in the pixel): the support test
    # with the levels keeps it alone (test_cloud_depth_levels.py). The ramps are tested without.
    assert depth_level_step(floor).views[0]["quantized"]
    assert flying_pixel_grid_mask(floor, factor=3.0, min_support=3).mean() > 0.85
    off = np.zeros(floor.shape[:2])
    plain = flying_pixel_grid_mask(floor, factor=3.0, min_support=3, level_step=off)
    kept = flying_pixel_grid_mask(floor, factor=3.0, min_support=3, ramps=True, level_step=off)
    assert plain.mean() < 0.1  # the support test calls almost all of it flying
    # With ramps every pixel stays but the image's border: two columns at each side (a ramp is
    # five pixels along a row) and the top and bottom rows (no neighbour across the row).
    assert kept[1:-1, 2:-2].all() and kept.mean() > 0.85
    grid, flying, t = _step_edge(rng, views=2)
    with_ramps = flying_pixel_grid_mask(grid, factor=3.0, min_support=3, ramps=True)
    assert np.array_equal(with_ramps, flying_pixel_grid_mask(grid, factor=3.0, min_support=3))
    cloud = PointCloud(points=floor.reshape(-1, 3), grid=floor.shape[:2])
    assert flying_pixel_mask(cloud, 3.0, 3, ramps=True, level_step=off).mean() > 0.85


def test_stretched_runs_keep_a_noisy_grazing_surface_and_leave_the_edge_alone(rng):
    # The grazing floor with depth noise along the rays of 1.5 footprints (the cabinet's side
    # at one view, EXPERIMENTS.md 5.8): the ramps' step ratio and bend fail on part of it.
    # Measured at seeds 0-2: ramps keep 76-79 %, ramps + stretched runs 99-100 %.
    floor = _grazing_floor()
    footprint = np.median(np.linalg.norm(np.diff(floor, axis=0), axis=-1))
    rays = floor / np.linalg.norm(floor, axis=-1, keepdims=True)
    noisy = floor + (1.5 * footprint * rng.normal(size=floor.shape[:2]))[..., None] * rays
    ramps = flying_pixel_grid_mask(noisy, 3.0, 3, ramps=True)
    stretched = flying_pixel_grid_mask(noisy, 3.0, 3, ramps=True, stretched=True)
    assert ramps.mean() <= 0.85 and stretched.mean() >= 0.97
    assert stretched[1:-1, 2:-2].mean() >= 0.99  # the border: runs end there
    # On the step edge no window is stretched: the same mask, flying pixels dropped as before.
    grid, _, _ = _step_edge(rng, views=2)
    np.testing.assert_array_equal(
        flying_pixel_grid_mask(grid, 3.0, 3, ramps=True, stretched=True),
        flying_pixel_grid_mask(grid, 3.0, 3, ramps=True),
    )


def test_prepare_cloud_keeps_stretched_runs_on_single_views_only(rng):
    floor = _grazing_floor()
    footprint = np.median(np.linalg.norm(np.diff(floor, axis=0), axis=-1))
    rays = floor / np.linalg.norm(floor, axis=-1, keepdims=True)
    noisy = floor + (1.5 * footprint * rng.normal(size=floor.shape[:2]))[..., None] * rays
    common = dict(flying_factor=3.0, flying_ramps=True, flying_stretched="single_view")
    one = PointCloud(points=noisy.reshape(-1, 3), grid=noisy.shape[:2])
    two = PointCloud(points=np.concatenate([noisy, noisy]).reshape(-1, 3), grid=noisy.shape[:2])
    _, _, rep_one = prepare_cloud(one, n_points=len(one), **common)
    _, _, rep_two = prepare_cloud(two, n_points=len(two), **common)
    _, _, rep_off = prepare_cloud(one, n_points=len(one), **{**common, "flying_stretched": "off"})
    assert rep_one["n_flying_dropped"] < rep_off["n_flying_dropped"]
    assert rep_two["n_flying_dropped"] == 2 * rep_off["n_flying_dropped"]  # two views: no runs
    with pytest.raises(CloudError, match="flying_stretched"):
        prepare_cloud(one, n_points=len(one), **{**common, "flying_stretched": "sometimes"})


def test_nan_pixels_and_isolated_returns(rng):
    grid, flying, _ = _step_edge(rng)
    grid = grid.copy()
    grid[0, 10:15, 5:10] = np.nan  # a hole of no return
    grid[0, 12, 7] = grid[0, 12, 7] * 0 + [0.0, 0.0, 1.2]  # a lone return inside it, in free space
    keep = flying_pixel_grid_mask(grid[0], factor=3.0, min_support=3)  # one (H, W, 3) image
    assert keep.shape == grid.shape[1:3]
    assert not keep[12, 7]  # no neighbour supports it
    assert not keep[10:15, 5:10].any()  # NaN pixels are never kept
    ring = np.zeros(keep.shape, bool)
    ring[9:16, 4:11] = True
    ring[10:15, 5:10] = False
    assert keep[ring & ~flying[0]].all()  # the hole's rim is real surface


def test_scale_free(rng):
    grid, _, _ = _step_edge(rng)
    np.testing.assert_array_equal(
        flying_pixel_grid_mask(grid, 3.0, 3), flying_pixel_grid_mask(grid * 0.01 + 5.0, 3.0, 3)
    )


def test_bad_input_is_named():
    with pytest.raises(CloudError, match=r"\(H, W, 3\) or \(V, H, W, 3\)"):
        flying_pixel_grid_mask(np.zeros((10, 3)), 3.0, 3)
    with pytest.raises(CloudError, match="factor"):
        flying_pixel_grid_mask(np.zeros((4, 4, 3)), 0.0, 3)
    with pytest.raises(CloudError, match="min_support"):
        flying_pixel_grid_mask(np.zeros((4, 4, 3)), 3.0, 9)
    with pytest.raises(CloudError, match="no pixel grid"):
        flying_pixel_mask(PointCloud(points=np.zeros((4, 3))), 3.0, 3)


def test_point_cloud_grid_is_validated_and_dropped_by_select():
    pts = np.zeros((2 * 3 * 4, 3))
    cloud = PointCloud(points=pts, grid=(3, 4))
    assert cloud.grid == (3, 4) and cloud.n_images == 2 and cloud.grid_points().shape == (2, 3, 4, 3)
    assert "grid=2x3x4" in repr(cloud)
    assert cloud.select(np.arange(5)).grid is None
    with pytest.raises(CloudError, match="whole 5 x 5 images"):
        PointCloud(points=pts, grid=(5, 5), source="scan.pcd")
    with pytest.raises(CloudError, match=r"\(height, width\)"):
        PointCloud(points=pts, grid=(3, 4, 2))  # pyright: ignore[reportArgumentType]  (the bad input under test)
    with pytest.raises(CloudError, match=">= 1"):
        PointCloud(points=pts, grid=(0, 4))
    with pytest.raises(CloudError, match="not an organised cloud"):
        PointCloud(points=pts).grid_points()


def test_prepare_cloud_filters_organised_clouds_only(rng):
    grid, flying, _ = _step_edge(rng)
    pts = grid.reshape(-1, 3).copy()
    pts[::17] = np.nan  # dropouts: the rows stay, as an organised scan's do
    n_finite = int(np.isfinite(pts).all(axis=1).sum())
    organised = PointCloud(points=pts, grid=grid.shape[1:3])
    plain = PointCloud(points=pts)
    base, sim_base, rep_base = prepare_cloud(organised, n_points=len(pts))
    kept, sim, rep = prepare_cloud(organised, n_points=len(pts), flying_factor=3.0, flying_min_support=3)
    untouched, sim_plain, rep_plain = prepare_cloud(plain, n_points=len(pts), flying_factor=3.0)
    assert rep["flying_filter"] and rep["n_flying_dropped"] > 0
    assert len(kept) == n_finite - rep["n_flying_dropped"]
    assert not rep_plain["flying_filter"] and len(untouched) == n_finite == len(base)
    # The map to [-1, 1] is that of every finite point, the flying pixels included.
    np.testing.assert_array_equal(sim.center, sim_base.center)
    assert sim.scale == sim_base.scale == sim_plain.scale
    # The points kept are the finite rows the grid mask keeps, in order.
    mask = flying_pixel_mask(organised, 3.0, 3)
    np.testing.assert_array_equal(kept.points, sim.to_normalized(organised.points[mask]))
    assert not rep_base["flying_filter"] and rep_base["n_flying_dropped"] == 0


def _noisy_step(rng, height=30, width=40):
    v, u = np.mgrid[0:height, 0:width]
    x, y = (u - width / 2 + 0.5) / FOCAL, (v - height / 2 + 0.5) / FOCAL
    exact = np.where(u < width // 2, NEAR, FAR)
    z = exact + NOISE * rng.normal(size=exact.shape)
    return np.stack([x * z, y * z, z], axis=-1), exact, u


@pytest.mark.parametrize("fit", ["affine", "plane"])
def test_plane_smoothing_cuts_noise_and_keeps_the_edge(rng, fit):
    grid, exact, u = _noisy_step(rng)
    smoothed = plane_smoothed_grid(grid, factor=3.0, fit=fit)
    # Distance to the true wall planes z = NEAR / FAR, away from the image border.
    inner = np.zeros(exact.shape, bool)
    inner[2:-2, 2:-2] = True
    before = np.abs(grid[..., 2] - exact)[inner]
    after = np.abs(smoothed[..., 2] - exact)[inner]
    assert after.std() * SMOOTH_GAIN < before.std()
    # The edge columns stay on their own walls: no point is pulled across the jump.
    for col in (u == 19) | (u == 20), (u == 21) | (u == 18):
        assert np.abs(smoothed[..., 2] - exact)[col].max() < 4 * NOISE


def test_plane_smoothing_leaves_nan_and_isolated_pixels(rng):
    grid, _, _ = _noisy_step(rng)
    grid[5:10, 5:10] = np.nan
    grid[7, 7] = [0.0, 0.0, 1.2]  # alone in a hole: no plane to fit
    hole = np.isnan(grid).any(axis=-1)
    smoothed = plane_smoothed_grid(grid[None], factor=3.0)[0]
    assert np.isnan(smoothed[hole]).all() and np.isfinite(smoothed[~hole]).all()
    np.testing.assert_array_equal(smoothed[7, 7], grid[7, 7])
    with pytest.raises(CloudError, match="plane smoothing"):
        plane_smoothed_grid(np.zeros((5, 3)), 3.0)


def _head_on_plane(rng, noise_over_footprint, depth=2.0, height=40, width=60):
    """(grid, z exact): a wall at ``depth`` seen head-on, depth noise of the given multiple of
    the pixel footprint (depth / FOCAL)."""
    v, u = np.mgrid[0:height, 0:width]
    x, y = (u - width / 2 + 0.5) / FOCAL, (v - height / 2 + 0.5) / FOCAL
    z = depth + noise_over_footprint * depth / FOCAL * rng.normal(size=(height, width))
    return np.stack([x * z, y * z, z], axis=-1), depth


def test_affine_fit_smooths_where_the_depth_noise_exceeds_the_footprint(rng):
    # The trap of the orthogonal plane fit (EXPERIMENTS.md 5.8): with depth noise 2.5 pixel
    # footprints (the office's far band at one view), the 5 x 5 window's scatter is widest
    # along the ray, so the plane's normal comes from the noise and the noise stays. The affine
    # fit on the pixel offsets regresses on noise-free pixel coordinates. Measured: gain 2.8
    # (affine) and 1.09 (plane) at this seed; asked: >= 2.5 and <= 1.5.
    grid, depth = _head_on_plane(rng, 2.5)
    inner = (slice(2, -2), slice(2, -2))
    before = np.std(grid[inner][..., 2] - depth)
    gain = {
        fit: before / np.std(plane_smoothed_grid(grid, 3.0, fit=fit)[inner][..., 2] - depth)
        for fit in ("affine", "plane")
    }
    assert gain["affine"] >= 2.5 and gain["plane"] <= 1.5, gain


def test_affine_fit_keeps_a_tilted_plane_exactly():
    # Its smoothed point is an affine combination of points of the surface, so on a plane it
    # stays on the plane whatever the perspective (to float64 rounding, 1e-12 m asked).
    v, u = np.mgrid[0:30, 0:40]
    rays = np.stack([(u - 19.5) / FOCAL, (v - 14.5) / FOCAL, np.ones(u.shape)], axis=-1)
    normal = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    grid = rays * (2.0 / (rays @ normal))[..., None]  # the plane normal . p = 2
    smoothed = plane_smoothed_grid(grid, 3.0, fit="affine")
    np.testing.assert_allclose(smoothed @ normal, 2.0, atol=1e-12)


def test_affine_fit_does_not_extrapolate(rng):
    # A 3 x 3 patch of returns: the centre's fit has the variance of 1/9 of a pixel's noise
    # and moves; a corner's would be 1/9 + 1/3 (its pixels all to one side, more than
    # AFFINE_MAX_VARIANCE = 1/4), so it stays where it was measured.
    grid, _ = _head_on_plane(rng, 0.5, height=9, width=9)
    grid[:3] = np.nan
    grid[6:] = np.nan
    grid[:, :3] = np.nan
    grid[:, 6:] = np.nan
    smoothed = plane_smoothed_grid(grid, 3.0, fit="affine")
    np.testing.assert_array_equal(smoothed[3, 3], grid[3, 3])
    assert not np.array_equal(smoothed[4, 4], grid[4, 4])


def test_affine_fit_leaves_pixels_whose_support_spans_one_image_line(rng):
    # a one-pixel-wide horizontal line (a wire) in an image without other returns: its
    # neighbours all lie on one image row, so no affine map of two pixel directions fits
    grid = np.full((9, 20, 3), np.nan)
    xs = np.arange(20) / FOCAL
    grid[4] = np.stack([xs, np.zeros(20), 1.0 + 0.01 * rng.normal(size=20)], axis=-1)
    np.testing.assert_array_equal(plane_smoothed_grid(grid, 3.0, fit="affine"), grid)
    with pytest.raises(CloudError, match="fit must be one of"):
        plane_smoothed_grid(grid, 3.0, fit="quadric")


def test_prepare_cloud_smooths_organised_clouds_only(rng):
    grid, _, _ = _noisy_step(rng)
    pts = grid.reshape(-1, 3)
    smooth, sim, rep = prepare_cloud(PointCloud(points=pts, grid=grid.shape[:2]), n_points=len(pts), smooth_factor=3.0)
    plain, sim_plain, rep_plain = prepare_cloud(PointCloud(points=pts), n_points=len(pts), smooth_factor=3.0)
    assert rep["smoothed"] and not rep_plain["smoothed"]
    assert sim.scale == sim_plain.scale  # the map is that of the points as given
    expected = sim.to_normalized(plane_smoothed_grid(grid.astype(np.float32), 3.0).reshape(-1, 3)).astype(np.float32)
    np.testing.assert_allclose(smooth.points, expected, atol=1e-6)
    np.testing.assert_array_equal(plain.points, sim.to_normalized(pts.astype(np.float32)))


def test_quick_preset_cleans_a_scan_on_its_grid_or_by_density_without_it(rng):
    """UDFConfig.quick: the grid stages on an organised cloud with its grid, the sparse-point
    filter on one that kept only its NaN rows, neither on a cloud without NaN rows."""
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.train import prepare_points

    grid, flying, _ = _step_edge(rng)
    pts = grid.reshape(-1, 3).copy()
    pts[::23] = np.nan
    finite = np.isfinite(pts).all(axis=1)
    config = UDFConfig.quick(n_points=500, surface_batch=100)
    on_grid = prepare_points(PointCloud(points=pts, grid=grid.shape[1:3]), config)
    prep = on_grid.report["preprocessing"]
    assert prep["flying_filter"] and prep["smoothed"] and not prep["sparse_filter"]
    assert prep["n_flying_dropped"] > 0 and len(on_grid.full) == finite.sum() - prep["n_flying_dropped"]
    assert len(on_grid.given) == finite.sum()  # the safety truth: every finite point as given
    flat = prepare_points(PointCloud(points=pts), config).report["preprocessing"]
    assert flat["sparse_filter"] and not flat["flying_filter"] and not flat["smoothed"]
    clean = prepare_points(PointCloud(points=pts[finite]), config).report["preprocessing"]
    assert not (clean["sparse_filter"] or clean["flying_filter"] or clean["smoothed"])


def test_prepared_points_name_the_input_rows_they_kept(rng):
    """PreparedPoints.kept_rows: the input rows of ``full``, through the flying-pixel filter,
    the sparse-point filter and both (without smoothing the points are those rows exactly)."""
    from vger_jax.cloud import flying_pixel_mask
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.outliers import sparse_point_mask
    from vger_jax.udf.train import prepare_points

    grid, _, _ = _step_edge(rng)
    pts = grid.reshape(-1, 3).copy()
    pts[::23] = np.nan
    pts[5] = [3.0, 3.0, 3.0]  # a stray point for the sparse-point filter
    finite = np.flatnonzero(np.isfinite(pts).all(axis=1))
    organised = PointCloud(points=pts, grid=grid.shape[1:3])
    fly = UDFConfig.quick(n_points=500, surface_batch=100, smooth_factor=None)
    both = UDFConfig.quick(n_points=500, surface_batch=100, smooth_factor=None, outlier_when="always")
    for cloud, config in ((organised, fly), (PointCloud(points=pts), fly), (organised, both)):
        prepared = prepare_points(cloud, config)
        rows = prepared.kept_rows
        assert len(rows) == len(prepared.full) and np.all(np.diff(rows) > 0) and np.isin(rows, finite).all()
        np.testing.assert_allclose(prepared.transform.to_world(prepared.full), pts[rows], atol=1e-5)
    # The rows are those of the filters run by hand, in prepare_points' order.
    expected = finite[flying_pixel_mask(organised, 3.0, 3, ramps=True)[finite]]
    expected = expected[sparse_point_mask(prepared.transform.to_normalized(pts[expected]), 4.0, 3)]
    np.testing.assert_array_equal(prepared.kept_rows, expected)
    assert 5 not in prepared.kept_rows


def test_config_validates_the_grid_stages():
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.outliers import sparse_filter_applies

    for bad, word in (
        (dict(flying_factor=0.0), "flying_factor"),
        (dict(flying_min_support=9), "flying_min_support"),
        (dict(smooth_factor=-1.0), "smooth_factor"),
        (dict(smooth_fit="quadric"), "smooth_fit"),
        (dict(flying_stretched="sometimes"), "flying_stretched"),
        (dict(outlier_when="sometimes"), "outlier_when"),
    ):
        with pytest.raises(ValueError, match=word):
            UDFConfig(**bad)
    assert [sparse_filter_applies("flattened", nan, grid) for nan, grid in ((1, 0), (1, 1), (0, 0))] == [
        True,
        False,
        False,
    ]
    assert sparse_filter_applies("nonfinite", True, True) and sparse_filter_applies("always", False, False)
    with pytest.raises(ValueError, match="outlier_when"):
        sparse_filter_applies("sometimes", True, True)


def test_plane_smoothing_support_and_footprint_on_a_plane():
    # a noise-free plane seen head-on at 1 cm pixels: every window neighbour passes the
    # smoothing's test away from the border, a pixel without a return has none
    ys, xs = np.mgrid[0:12, 0:16].astype(np.float64)
    plane = np.stack([0.01 * xs, 0.01 * ys, np.full_like(xs, 2.0)], -1)
    plane[5, 7] = np.nan
    support = plane_smoothing_support(plane, 3.0)[0]
    assert support[5, 7] == 0 and np.allclose(support[2, 2:-2], 1.0)
    assert support[5, 6] == pytest.approx(23 / 24)  # its no-return neighbour is not on the surface
    np.testing.assert_allclose(pixel_footprint(plane)[0][np.isfinite(plane[..., 0])], 0.01)
