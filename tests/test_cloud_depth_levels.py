"""Depth levels of a quantized sensor in the flying-pixel filter (vger_jax.cloud.flying,
``depth_level_step``): a return one level off its neighbours is kept, a flying pixel across an
edge still goes, and a sensor without levels is left exactly as before."""

from __future__ import annotations

import numpy as np
import pytest

from vger_jax.cloud import PointCloud, flying_pixel_grid_mask, prepare_cloud
from vger_jax.cloud.flying import depth_level_step

FOCAL = 500.0  # px: a footprint of 1 cm at 5 m, the Kinect's at that range
BASELINE = 0.075  # m; disparity d = FOCAL * BASELINE / z px, measured in steps of 1/8 px
SUBPIXEL = 8.0
HEIGHT, WIDTH = 48, 64
STEP_TOLERANCE = 0.05  # the found step against the disparity model's, relative (measured 0.018)


def _quantize(z: np.ndarray) -> np.ndarray:
    disparity = np.round(SUBPIXEL * FOCAL * BASELINE / z) / SUBPIXEL
    return FOCAL * BASELINE / disparity


def _level_below(z: np.ndarray) -> np.ndarray:
    """The depth one level farther than the quantized z (one disparity step less)."""
    return FOCAL * BASELINE / (FOCAL * BASELINE / z - 1.0 / SUBPIXEL)


def _scan(rng, speckle=0.03, box=True):
    """(H, W, 3) points of a quantized sensor at the origin looking along +z at a wall tilted
    about the image's y axis from 3.5 to 5.5 m, with a fronto-parallel box at 2 m in the left
    third whose last column has flying pixels where a random share t of the jump falls in 0.2-0.8 (quantized), and
    ``speckle`` of the wall's pixels one level farther than their neighbours. Returns (grid,
    speckle mask, flying mask, t of the flying pixels)."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    x, y = (u - WIDTH / 2 + 0.5) / FOCAL, (v - HEIGHT / 2 + 0.5) / FOCAL
    wall = 3.5 + 2.0 * u / (WIDTH - 1)
    z = _quantize(wall)
    speckled = (rng.random(z.shape) < speckle) & (u > WIDTH // 3 + 2)
    z = np.where(speckled, _level_below(z), z)
    flying = np.zeros(z.shape, bool)
    t = rng.random(z.shape)
    if box:
        inside = u < WIDTH // 3
        z = np.where(inside, _quantize(np.full(z.shape, 2.0)), z)
        flying = (u == WIDTH // 3 - 1) & (t > 0.2) & (t < 0.8)
        z = np.where(flying, _quantize(2.0 + t * (wall - 2.0)), z)
    return np.stack([x * z, y * z, z], axis=-1), speckled, flying, t


def test_levels_of_a_quantized_view_follow_the_disparity_step(rng):
    grid, _, _, _ = _scan(rng, speckle=0.0)
    levels = depth_level_step(grid)
    assert levels.step.shape == (1, HEIGHT, WIDTH)
    view = levels.views[0]
    assert view["quantized"] and view["levels"] >= 16
    assert view["step_power"] == pytest.approx(2.0, abs=0.01)  # disparity steps: dz ~ z^2 (measured 1.9999)
    z = grid[..., 2]
    model = (_level_below(z) - z) * np.linalg.norm(grid, axis=-1) / z  # one level along the ray
    # Everywhere, the box too: its level at 2 m lies 1.5 m from the wall's, no level between.
    np.testing.assert_allclose(levels.step[0], model, rtol=STEP_TOLERANCE)


def test_one_level_off_is_kept_and_flying_pixels_still_go(rng):
    grid, speckled, flying, t = _scan(rng)
    plain = flying_pixel_grid_mask(grid, 3.0, 3, level_step=np.zeros(grid.shape[:2]))
    kept = flying_pixel_grid_mask(grid, 3.0, 3)  # the levels found from the grid
    # Without the levels the filter drops the speckle (it lies 4-10 footprints off its wall;
    # measured 40 of 56) ...
    assert (~plain & speckled).sum() >= 0.5 * speckled.sum()
    # ... with them every speckle pixel stays, ...
    assert kept[speckled].all()
    # ... and the flying pixels, 20-80 % of the way across the 1.5-2 m jump, still go.
    assert not kept[flying].any()
    assert flying.sum() >= 10  # measured 24


def test_continuous_depths_have_no_levels_and_the_same_mask(rng):
    grid, _, _, _ = _scan(rng, speckle=0.0)
    z = grid[..., 2] * (1.0 + 0.003 * rng.standard_normal(grid.shape[:2]))  # continuous noise instead
    noisy = grid / grid[..., 2:3] * z[..., None]
    levels = depth_level_step(noisy)
    assert not levels.views[0]["quantized"]
    assert not levels.step.any()
    np.testing.assert_array_equal(
        flying_pixel_grid_mask(noisy, 3.0, 3, ramps=True),
        flying_pixel_grid_mask(noisy, 3.0, 3, ramps=True, level_step=np.zeros(noisy.shape[:2])),
    )


def test_levels_are_found_in_a_world_frame_too(rng):
    """The levels come from each view's fitted projection, not from z: a moved sensor gives the
    same steps (in a frame where no coordinate is the depth)."""
    grid, _, _, _ = _scan(rng, speckle=0.0)
    angle = np.radians(35.0)
    rot = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])
    moved = grid @ rot.T + np.array([1.0, -2.0, 0.5])
    a, b = depth_level_step(grid), depth_level_step(moved)
    assert b.views[0]["quantized"]
    np.testing.assert_allclose(b.step, a.step, rtol=1e-6)


def test_prepare_cloud_reports_the_levels(rng):
    grid, _, _, _ = _scan(rng)
    cloud = PointCloud(points=grid.reshape(-1, 3), grid=grid.shape[:2])
    _, _, report = prepare_cloud(cloud, n_points=len(cloud), flying_factor=3.0, flying_min_support=3)
    (view,) = report["depth_levels"]
    assert view["quantized"] and view["step_min"] > 0
    assert view["step_max"] == pytest.approx(depth_level_step(grid).step.max())
    _, _, report = prepare_cloud(cloud, n_points=len(cloud))  # no flying-pixel filter: nothing found
    assert report["depth_levels"] is None


def test_fit_summary_names_the_levels(rng):
    from pathlib import Path

    from vger_jax.commands.fit import summarize_fit

    grid, _, _, _ = _scan(rng)
    cloud = PointCloud(points=grid.reshape(-1, 3), grid=grid.shape[:2])
    _, _, prep = prepare_cloud(cloud, n_points=len(cloud), flying_factor=3.0, flying_min_support=3)
    metrics = {
        "steps": 1,
        "accuracy": {"training_distribution": {"all": {"mean": 0.0, "median": 0.0, "p90": 0.0}}},
        "report": {
            "n_points": 1,
            "nn_backend": "brute",
            "timings": {"compile_s": 0.0, "train_s": 0.0, "steps_per_s": None},
            "preprocessing": prep,
        },
    }
    line = summarize_fit(metrics, Path("fit")).splitlines()[-1]
    view = prep["depth_levels"][0]
    assert line.startswith("  depth levels (a quantized sensor): 1 of 1 view(s)")
    assert f"{view['levels']}-{view['levels']} levels" in line and f"{view['step_max']:.3g}" in line
    prep["depth_levels"] = [dict(view, quantized=False)]  # no levels: no line
    assert "depth levels" not in summarize_fit(metrics, Path("fit"))


def test_flat_faces_at_random_depths_are_not_levels(rng):
    """Twenty noise-free walls facing the image at random depths: twenty exact depths, each on
    many pixels (every return on a tight level), but their spacings follow no power law of the
    depth as a sensor's steps do, so the view is not quantized."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    x, y = (u - WIDTH / 2 + 0.5) / FOCAL, (v - HEIGHT / 2 + 0.5) / FOCAL
    z = rng.uniform(2.0, 5.0, 20)[u * 20 // WIDTH]
    (view,) = depth_level_step(np.stack([x * z, y * z, z], axis=-1)).views
    assert view["levels"] == 20 and not view["quantized"]
    assert view["step_residual_p90"] > 0.1  # the PCL scans: 0.02-0.04
