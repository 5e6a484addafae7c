"""Cleaning, normalising and subsampling clouds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from vger_jax.cloud import (
    CloudError,
    PointCloud,
    Similarity,
    drop_nonfinite,
    farthest_point_indices,
    filter_confidence,
    load_cloud,
    normalize_cloud,
    prepare_cloud,
    save_cloud,
    subsample_cloud,
)
from vger_jax.storage import to_json

ROUND_TRIP_ATOL = 1e-12  # float64 world -> normalised -> world


@pytest.fixture
def cloud(rng):
    n = 2000
    pts = rng.normal(size=(n, 3)) * [2.0, 0.5, 1.0] + [10.0, -3.0, 0.5]
    return PointCloud(
        points=pts,
        colors=rng.integers(0, 256, (n, 3)).astype(np.uint8),
        confidence=rng.random(n),
        source="scene.ply",
    )


# ------------------------------------------------------------------------------ Similarity


def test_similarity_round_trip_and_dict(rng):
    sim = Similarity(center=[1.0, -2.0, 3.0], scale=2.5)
    x = rng.normal(size=(50, 3))
    np.testing.assert_allclose(sim.to_world(sim.to_normalized(x)), x, atol=ROUND_TRIP_ATOL)
    np.testing.assert_allclose(sim.to_normalized(x), (x - [1.0, -2.0, 3.0]) / 2.5)
    assert sim.to_normalized(x.astype(np.float32)).dtype == np.float32
    back = Similarity.from_dict(json.loads(json.dumps(sim.to_dict())))
    np.testing.assert_array_equal(back.center, sim.center)
    assert back.scale == sim.scale
    # Distances scale by `scale` in both directions.
    a, b = x[0], x[1]
    d_norm = np.linalg.norm(sim.to_normalized(a) - sim.to_normalized(b))
    np.testing.assert_allclose(sim.distance_to_world(d_norm), np.linalg.norm(a - b))
    ident = Similarity.identity()
    np.testing.assert_array_equal(ident.to_normalized(x), x)


@pytest.mark.parametrize("scale", [0.0, -1.0, np.nan, np.inf])
def test_similarity_rejects_bad_scale(scale):
    with pytest.raises(CloudError):
        Similarity(center=np.zeros(3), scale=scale)


def test_similarity_from_dict_missing_key():
    with pytest.raises(CloudError, match="center"):
        Similarity.from_dict({"scale": 1.0})


# --------------------------------------------------------------------------- normalisation


def test_normalize_maps_bbox_into_unit_cube(cloud):
    norm, sim = normalize_cloud(cloud)
    p = norm.points
    assert p.dtype == np.float32
    assert np.abs(p).max() == pytest.approx(1.0, abs=1e-7)
    assert (np.abs(p) <= 1.0).all()
    np.testing.assert_allclose((p.min(axis=0) + p.max(axis=0)) / 2, 0.0, atol=1e-6)  # bbox centred
    # Isotropic: pairwise distance ratios unchanged.
    d_world, d_norm = pdist(cloud.points[:50].astype(np.float64)), pdist(p[:50].astype(np.float64))
    np.testing.assert_allclose(d_norm * sim.scale, d_world, rtol=1e-5)
    world = sim.to_world(p.astype(np.float64))
    np.testing.assert_allclose(world, cloud.points, rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(norm.colors, cloud.colors)
    np.testing.assert_array_equal(norm.confidence, cloud.confidence)
    assert norm.source == cloud.source


def test_normalize_margin(cloud):
    norm, _ = normalize_cloud(cloud, margin=0.8)
    assert np.abs(norm.points).max() == pytest.approx(0.8, abs=1e-6)
    with pytest.raises(CloudError):
        normalize_cloud(cloud, margin=1.5)


def test_normalize_flat_and_collinear(rng):
    flat = PointCloud(np.c_[rng.random((100, 2)), np.full(100, 0.3)])  # zero extent in z
    norm, _ = normalize_cloud(flat)
    assert np.isfinite(norm.points).all() and np.abs(norm.points).max() == pytest.approx(1.0)
    np.testing.assert_array_equal(norm.points[:, 2], 0.0)
    t = rng.random(100)
    line = PointCloud(np.c_[t, 2 * t, np.full(100, -1.0)])  # zero extent in z, collinear in xy
    norm, sim = normalize_cloud(line)
    assert np.isfinite(norm.points).all() and np.abs(norm.points).max() == pytest.approx(1.0)
    assert sim.scale == pytest.approx((line.points[:, 1].max() - line.points[:, 1].min()) / 2)


@pytest.mark.parametrize("n", [1, 50])
def test_normalize_identical_points_error(n):
    with pytest.raises(CloudError, match="identical") as err:
        normalize_cloud(PointCloud(np.tile([1.0, 2.0, 3.0], (n, 1)), source="same.xyz"))
    assert "same.xyz" in str(err.value)


def test_normalize_rejects_nonfinite(cloud):
    pts = cloud.points.copy()
    pts[3] = np.nan
    with pytest.raises(CloudError, match="drop_nonfinite"):
        normalize_cloud(PointCloud(pts))


# ------------------------------------------------------------------------ non-finite, conf


def test_drop_nonfinite(cloud):
    pts, conf = cloud.points.copy(), cloud.confidence.copy()
    pts[[1, 5]] = np.nan
    pts[7, 2] = np.inf
    conf[9] = np.nan
    dirty = PointCloud(pts, cloud.colors, conf)
    clean = drop_nonfinite(dirty)
    keep = np.ones(len(cloud), bool)
    keep[[1, 5, 7, 9]] = False
    np.testing.assert_array_equal(clean.points, cloud.points[keep])
    np.testing.assert_array_equal(clean.colors, cloud.colors[keep])
    assert drop_nonfinite(cloud) is cloud  # nothing to drop: no copy


def test_drop_nonfinite_all_nan():
    with pytest.raises(CloudError, match="non-finite") as err:
        drop_nonfinite(PointCloud(np.full((5, 3), np.nan), source="holes.pcd"))
    assert "holes.pcd" in str(err.value)


def test_filter_confidence_threshold_and_percentile(cloud):
    kept = filter_confidence(cloud, threshold=0.7)
    np.testing.assert_array_equal(kept.points, cloud.points[cloud.confidence >= np.float32(0.7)])
    assert (kept.confidence >= np.float32(0.7)).all()
    top = filter_confidence(cloud, percentile=90)
    assert len(top) == pytest.approx(0.1 * len(cloud), abs=1)
    assert top.confidence.min() >= np.percentile(cloud.confidence, 90) - 1e-7
    kept = cloud.confidence >= top.confidence.min()
    np.testing.assert_array_equal(top.colors, cloud.colors[kept])
    assert len(filter_confidence(cloud, percentile=0)) == len(cloud)


def test_filter_confidence_errors(cloud):
    with pytest.raises(CloudError, match="exactly one"):
        filter_confidence(cloud)
    with pytest.raises(CloudError, match="exactly one"):
        filter_confidence(cloud, threshold=0.5, percentile=50)
    with pytest.raises(CloudError, match="none"):
        filter_confidence(PointCloud(cloud.points, source="bare.ply"), threshold=0.5)
    with pytest.raises(CloudError, match="scene.ply"):
        filter_confidence(cloud, threshold=2.0)  # nothing that confident
    with pytest.raises(CloudError, match="percentile"):
        filter_confidence(cloud, percentile=150)


# ----------------------------------------------------------------------------- subsampling


@pytest.mark.parametrize("method", ["uniform", "farthest"])
def test_subsample_sizes_and_determinism(cloud, method):
    a = subsample_cloud(cloud, 300, method=method, seed=1)
    b = subsample_cloud(cloud, 300, method=method, seed=1)
    c = subsample_cloud(cloud, 300, method=method, seed=2)
    assert len(a) == 300
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    # Distinct points of the original, attributes still aligned.
    assert len(np.unique(a.points, axis=0)) == 300
    d, idx = cKDTree(cloud.points).query(a.points)
    np.testing.assert_array_equal(d, 0.0)
    np.testing.assert_array_equal(a.colors, cloud.colors[idx])
    np.testing.assert_array_equal(a.confidence, cloud.confidence[idx])


@pytest.mark.parametrize("method", ["uniform", "farthest"])
def test_subsample_more_than_available_returns_all(cloud, method):
    assert subsample_cloud(cloud, len(cloud), method=method) is cloud
    assert len(subsample_cloud(cloud, 10 * len(cloud), method=method)) == len(cloud)


def test_subsample_bad_arguments(cloud):
    with pytest.raises(CloudError):
        subsample_cloud(cloud, 0)
    with pytest.raises(CloudError, match="method"):
        subsample_cloud(cloud, 10, method="poisson")


def test_farthest_point_sampling_covers_better(cloud):
    n = 100
    fps = subsample_cloud(cloud, n, method="farthest")
    uni = subsample_cloud(cloud, n, method="uniform")
    assert pdist(fps.points).min() > 2 * pdist(uni.points).min()
    # Coverage: the farthest any cloud point is from the sample.
    tree_cover = lambda s: cKDTree(s.points).query(cloud.points)[0].max()  # noqa: E731
    assert tree_cover(fps) < tree_cover(uni)


def test_farthest_point_indices_match_brute_force(rng):
    pts = rng.random((200, 3))
    got = farthest_point_indices(pts, 20, start=7)
    want = [7]
    for _ in range(19):
        d = np.min(np.linalg.norm(pts[:, None] - pts[want][None], axis=-1), axis=1)
        want.append(int(np.argmax(d)))
    np.testing.assert_array_equal(got, want)


# -------------------------------------------------------------------------------- pipeline


def test_prepare_cloud_reports_each_stage(cloud):
    pts = cloud.points.copy()
    pts[:10] = np.nan
    raw = PointCloud(pts, cloud.colors, cloud.confidence, source="scene.ply")
    out, sim, report = prepare_cloud(raw, n_points=500, confidence_percentile=50, seed=3)
    assert len(out) == 500 and (np.abs(out.points) <= 1.0).all()
    assert report["n_input"] == 2000 and report["n_finite"] == 1990
    assert report["n_confident"] == pytest.approx(995, abs=1)
    assert report["n_output"] == 500 and report["n_requested"] == 500
    assert report["confidence_threshold"] == pytest.approx(np.percentile(cloud.confidence[10:], 50))
    assert report["source"] == "scene.ply"
    assert Similarity.from_dict(report["similarity"]).scale == sim.scale
    json.loads(to_json(report))  # goes into metrics.json as is
    # Same seed, same result.
    again, _, _ = prepare_cloud(raw, n_points=500, confidence_percentile=50, seed=3)
    np.testing.assert_array_equal(again.points, out.points)


def test_prepare_cloud_without_confidence_filter(cloud):
    out, sim, report = prepare_cloud(PointCloud(cloud.points), n_points=5000)
    assert len(out) == len(cloud) and report["n_output"] == len(cloud)
    assert report["confidence_threshold"] is None
    assert np.abs(out.points).max() == pytest.approx(1.0)


def test_prepare_cloud_errors_name_stage_and_file(tmp_path, cloud):
    path = tmp_path / "holes.npz"
    pts = cloud.points.copy()
    pts[5:] = np.nan
    save_cloud(path, PointCloud(pts, confidence=cloud.confidence))
    loaded = load_cloud(path)
    with pytest.raises(CloudError, match="filter_confidence") as err:
        prepare_cloud(loaded, n_points=10, confidence_threshold=10.0)
    assert str(path) in str(err.value)
    with pytest.raises(CloudError, match="identical") as err:
        prepare_cloud(PointCloud(np.ones((4, 3)), source=str(path)), n_points=10)
    assert str(path) in str(err.value)
    with pytest.raises(CloudError, match="none"):
        prepare_cloud(PointCloud(cloud.points), n_points=10, confidence_threshold=0.5)
