"""Sensor-like organised depth: exact when the model is exact, and each degradation where it belongs."""

import numpy as np
import pytest

from vger_jax.scenes.render import render_views
from vger_jax.scenes.sensor import SensorModel, degrade_depth, depth_edges, sensor_cloud, sensor_scan
from vger_jax.scenes.suite import get_scene

W, H = 48, 36


@pytest.fixture(scope="module")
def table():
    scene = get_scene("table")
    camera = scene.input_camera(W, H)
    return scene, camera, render_views(scene, camera)


def test_exact_model_reproduces_the_renderer(table):
    scene, camera, views = table
    scan = sensor_scan(scene, camera, SensorModel.exact())
    assert scan.organised.shape == (H, W, 3) and scan.depth.shape == (H, W)
    ref, mask = views.points(0)
    np.testing.assert_array_equal(np.isfinite(scan.depth), mask)
    np.testing.assert_allclose(scan.organised[mask], ref, atol=1e-5)  # float32 storage of metres
    assert np.all(np.isnan(scan.organised[~mask]))
    np.testing.assert_allclose(scan.points, ref.astype(np.float32), atol=1e-5)


def test_default_model_has_nans_dropouts_and_flying_pixels_at_edges(table):
    scene, camera, views = table
    scan = sensor_scan(scene, camera)
    valid = views.valid[0]
    edge, _ = depth_edges(views.depth[0], valid, SensorModel().edge_jump)
    assert edge.any() and scan.flying.any()
    assert not np.any(scan.flying & ~edge)  # flying pixels only at depth edges
    lost = valid & ~np.isfinite(scan.depth)
    assert lost.sum() > 0 and np.all(np.isfinite(scan.points))
    assert len(scan.points) == int(np.isfinite(scan.depth).sum())


def test_flying_depth_lies_between_the_two_sides():
    depth = np.ones((6, 6))
    depth[:, 3:] = 2.0  # a step edge between columns 2 and 3
    valid = np.ones((6, 6), bool)
    model = SensorModel(noise_at_1m=0.0, dropout=0.0, flying_share=1.0, edge_dropout=0.0)
    z, flying = degrade_depth(depth, valid, model, np.random.default_rng(0))
    assert np.array_equal(flying[:, 2], np.ones(6, bool)) and flying.sum() == 6  # only the near side moves
    assert np.all((z[:, 2] >= 1.0) & (z[:, 2] <= 2.0)) and np.ptp(z[:, 2]) > 0
    np.testing.assert_array_equal(z[:, [0, 1, 3, 4, 5]], depth[:, [0, 1, 3, 4, 5]])


def test_noise_grows_with_range_as_the_model_says():
    rng = np.random.default_rng(1)
    model = SensorModel(noise_at_1m=0.01, noise_power=2.0, dropout=0.0, flying_share=0.0, edge_dropout=0.0)
    for z0 in (1.0, 2.0):
        depth = np.full((200, 200), z0)
        z, _ = degrade_depth(depth, np.ones_like(depth, bool), model, rng)
        # 40 000 samples: the std estimate is within ~1 % (5 sigma: 1.8 %)
        assert np.std(z - z0) == pytest.approx(0.01 * z0**2, rel=0.02)


def test_random_dropout_share_and_range_limit():
    depth = np.full((100, 100), 1.5)
    depth[:50] = 5.0
    z, _ = degrade_depth(
        depth,
        np.ones_like(depth, bool),
        SensorModel(noise_at_1m=0.0, dropout=0.1, flying_share=0.0, edge_dropout=0.0),
        np.random.default_rng(2),
    )
    assert np.all(np.isnan(z[:50]))  # beyond max_range = 4 m
    assert np.isnan(z[51:]).mean() == pytest.approx(0.1, abs=0.02)


def test_sensor_cloud_of_several_views_and_bad_model():
    pts, scans = sensor_cloud(get_scene("table"), n_views=2, width=24, height=18)
    assert len(scans) == 2 and pts.shape == (sum(len(s.points) for s in scans), 3)
    assert np.all(np.isfinite(pts))
    with pytest.raises(ValueError, match="dropout"):
        SensorModel(dropout=1.5)


def _two_layer_scan(with_nans: bool):
    """An organised 80 x 60 pinhole scan (camera at the origin looking +z): a wall at z = 1 (left
    half), a wall at z = 2 (right half), a real 1-pixel-wide pole at z = 0.7 in front of the
    left wall, flying pixels between the two walls at their edge, and NaN no-return pixels."""
    w, h, fl = 80, 60, 80.0
    z = np.where(np.arange(w)[None, :] < w // 2, 1.0, 2.0) * np.ones((h, 1))
    pole = np.zeros((h, w), bool)
    pole[10:50, 20] = True
    z[pole] = 0.7
    flying = np.zeros((h, w), bool)
    flying[2::5, w // 2 - 1] = True  # every 5th row of the edge column reads between the walls
    z[flying] = np.random.default_rng(1).uniform(1.2, 1.8, flying.sum())
    if with_nans:
        z[np.random.default_rng(2).random((h, w)) < 0.02] = np.nan
        flying &= np.isfinite(z)
        pole &= np.isfinite(z)
    v, u = np.mgrid[0:h, 0:w]
    pts = np.stack([(u - w / 2) / fl * z, (v - h / 2) / fl * z, z], -1).reshape(-1, 3)
    return pts, flying.reshape(-1), pole.reshape(-1)


@pytest.mark.parametrize("with_nans", [True, False])
def test_quick_drops_flying_pixels_of_an_organised_scan_and_keeps_a_thin_pole(with_nans):
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.train import prepare_points

    pts, flying, pole = _two_layer_scan(with_nans)
    config = UDFConfig.quick()
    prepared = prepare_points(PointCloud(pts), config)
    finite = np.all(np.isfinite(pts), axis=1)
    given = prepared.given  # normalised, the finite rows in order
    kept = {tuple(p) for p in np.round(prepared.full, 9)}
    is_kept = np.array([tuple(p) in kept for p in np.round(given, 9)])
    fly, pol = flying[finite], pole[finite]
    assert prepared.report["preprocessing"]["sparse_filter"] is with_nans
    if with_nans:  # an organised scan (NaN rows): the sparse-point filter runs
        assert fly.sum() >= 10 and not is_kept[fly].any()  # every flying pixel between the walls is gone
        assert is_kept[pol].all()  # the thin real pole stays
        assert is_kept[~fly].mean() > 0.995  # and the walls (their image corners may go)
    else:  # no NaN rows (a fused or already cleaned cloud): nothing is dropped
        assert is_kept.all()
