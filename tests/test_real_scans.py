"""The committed real scans (PCL test data, experiments/data/real_scans/) and the parts of
experiments/real_scans.py that need no fit: the files load as the organised scans they are,
the cleaning mask is the fit's own, and the goals keep their clearance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from _experiments import load_experiment

real_scans = load_experiment("real_scans")

# (file, finite points, depth range in metres) as documented in the data folder's README
EXPECTED = {
    "pcl_table": (209_280, (0.69, 2.60)),
    "pcl_office": (254_456, (1.83, 5.37)),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_real_scans_load_organised_with_their_documented_size(name):
    from vger_jax.cloud import load_cloud

    cloud = load_cloud(real_scans.DATA / real_scans.SCANS[name][0])
    pts = np.asarray(cloud.points)
    finite = np.all(np.isfinite(pts), axis=1)
    n_finite, (z_lo, z_hi) = EXPECTED[name]
    assert cloud.grid == (480, 640) and len(pts) == 480 * 640
    assert int(finite.sum()) == n_finite
    z = pts[finite, 2]
    assert z_lo <= z.min() and z.max() <= z_hi


def test_cleaning_mask_keeps_what_the_fit_keeps_and_goals_keep_their_clearance():
    from vger_jax.cloud import load_cloud
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.train import prepare_points

    cloud = load_cloud(real_scans.DATA / real_scans.SCANS["pcl_office"][0])
    config = UDFConfig.quick()
    prepared = prepare_points(cloud, config)
    keep = real_scans.cleaning_mask(cloud, prepared)
    pts = np.asarray(cloud.points, np.float64)
    finite = pts[np.all(np.isfinite(pts), axis=1)]
    assert keep.shape == (len(finite),) and 0 < (~keep).sum() < 0.2 * len(finite)
    assert keep.sum() == len(prepared.full)  # one kept row per point the fit keeps
    goals = real_scans.choose_goals(finite, 5, 0.3, seed=1)
    d, _ = cKDTree(finite).query(goals)
    assert goals.shape == (5, 3) and np.all(d >= 0.3)
    # on the line of sight of a scan point, nearer than it: in front of the measured surface
    assert np.all(np.linalg.norm(goals, axis=1) < np.linalg.norm(finite, axis=1).max())
    with pytest.raises(ValueError, match="clearance"):
        real_scans.choose_goals(finite, 5, 50.0, seed=1)


@pytest.mark.parametrize(
    ("name", "levels", "step_lo", "step_hi"),
    [("pcl_office", 125, 0.0117, 0.0915), ("pcl_table", 928, 0.00034, 0.00486)],
)
def test_the_real_scans_are_quantized_by_disparity(name, levels, step_lo, step_hi):
    """Both PCL scans measure disparity in steps (EXPERIMENTS.md 5.9): the Kinect's 125 depth
    levels are 1.2-9.1 cm apart along the ray, the stereo camera's 928 levels 0.3-4.9 mm; the
    fitted step grows as the depth squared."""
    from vger_jax.cloud import depth_level_step, load_cloud

    cloud = load_cloud(real_scans.DATA / real_scans.SCANS[name][0])
    (view,) = depth_level_step(cloud.grid_points()).views
    assert view["quantized"] and view["levels"] == levels
    assert view["step_power"] == pytest.approx(2.0, abs=0.005)  # measured 1.9996 and 2.0001
    assert view["step_residual_p90"] < 0.05  # measured 0.040 and 0.021 (the bound: 0.1)
    assert view["step_min"] == pytest.approx(step_lo, rel=0.01)
    assert view["step_max"] == pytest.approx(step_hi, rel=0.01)


def test_presets_by_name_and_the_npz_copies(tmp_path):
    """--preset takes UDFConfig's presets and field_trust's variants (the paper's recipe with
    quick's cleaning, for the GPU); --write-npz copies a scan exactly, grid included, for a
    machine without open3d (--clouds-dir)."""
    from vger_jax.cloud import load_cloud

    assert real_scans.resolve_preset("quick") == ("quick", {})
    base, overrides = real_scans.resolve_preset("paper_grid_clean")
    assert base == "paper_grid" and overrides["flying_factor"] == 3.0
    with pytest.raises(ValueError, match="paper_grid_clean"):
        real_scans.resolve_preset("nope")
    real_scans.main(["--scans", "pcl_table", "--write-npz", str(tmp_path)])
    copy = load_cloud(tmp_path / "table_scene_mug_stereo_textured.npz")
    original = load_cloud(real_scans.DATA / real_scans.SCANS["pcl_table"][0])
    assert copy.grid == original.grid == (480, 640)
    np.testing.assert_array_equal(copy.points, original.points)
