"""Chamfer distance (against brute force), ICP alignment, the [-1, 1] protocol."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vger_jax.metrics.reconstruction import chamfer_distance, icp_align, nearest_distances, reconstruction_error
from vger_jax.scenes import get_scene


def _brute_chamfer(a, b):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return d.min(axis=1).mean() + d.min(axis=0).mean(), d.min(axis=1).mean(), d.min(axis=0).mean()


def test_chamfer_matches_brute_force(rng):
    a = rng.normal(size=(300, 3))
    b = rng.normal(size=(200, 3)) * 0.7 + 0.1
    result = chamfer_distance(a, b)
    expected = _brute_chamfer(a, b)
    np.testing.assert_allclose((result.chamfer, result.accuracy, result.completeness), expected, rtol=1e-12)


def test_chamfer_of_a_cloud_with_itself_is_zero(rng):
    a = rng.normal(size=(500, 3))
    assert chamfer_distance(a, a).chamfer == 0.0
    assert reconstruction_error(a, a).chamfer == pytest.approx(0.0, abs=1e-9)
    assert reconstruction_error(a, a, icp=False).chamfer == 0.0


def test_one_sided_terms_tell_missing_from_spurious(rng):
    ref = rng.uniform(-1, 1, size=(2000, 3))
    half = ref[ref[:, 0] < 0]  # half the surface missing: completeness suffers, accuracy not
    r = chamfer_distance(half, ref)
    assert r.accuracy == 0.0 and r.completeness > 0.1
    spurious = np.concatenate([ref, ref[:200] + [0.0, 0.0, 3.0]])  # extra points in free space
    r = chamfer_distance(spurious, ref)
    assert r.completeness == 0.0 and r.accuracy > 0.1


def test_icp_recovers_a_small_rigid_transform():
    ref = get_scene("table").reference_points(5000)
    ref = (ref - ref.mean(0)) / np.abs(ref - ref.mean(0)).max()
    R = Rotation.from_rotvec(
        np.deg2rad(3.0) * np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    ).as_matrix()
    t = np.array([0.02, -0.015, 0.01])
    moved = ref @ R.T + t
    aligned, result = icp_align(moved, ref, max_correspondence_distance=0.1, max_iterations=100)
    inverse = np.eye(4)
    inverse[:3, :3], inverse[:3, 3] = R.T, -R.T @ t
    np.testing.assert_allclose(result.transformation, inverse, atol=2e-3)
    assert result.fitness > 0.99
    assert np.abs(aligned - ref).max() < 5e-3
    before = reconstruction_error(moved, ref, icp=False).chamfer
    after = reconstruction_error(moved, ref).chamfer
    assert after < 0.1 * before


def test_normalization_modes(rng):
    ref = rng.uniform(-0.5, 0.5, size=(1000, 3))
    doubled = 2.0 * ref + 3.0  # same shape at another scale and place
    assert reconstruction_error(doubled, ref, normalization="each").chamfer == pytest.approx(0.0, abs=1e-6)
    assert reconstruction_error(doubled, ref, normalization="reference", icp=False).chamfer > 1.0
    with pytest.raises(ValueError, match="'reference' or 'each'"):
        reconstruction_error(ref, ref, normalization="own")


def test_bad_inputs():
    with pytest.raises(ValueError, match="non-empty"):
        nearest_distances(np.zeros((0, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="non-empty"):
        reconstruction_error(np.full((3, 3), np.nan), np.zeros((4, 3)))
