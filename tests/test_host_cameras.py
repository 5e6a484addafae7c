"""Intrinsics, look-at poses and Seva-style camera paths."""

import numpy as np
import pytest

from vger_jax.host import (
    CAMERA_PRESETS,
    camera_path,
    fov_from_intrinsics,
    intrinsics_from_fov,
    look_at_c2w,
    look_at_camera,
)

EYE, TARGET = np.array([0.6, -1.9, 1.3]), np.array([0.0, 0.1, 0.5])


def test_intrinsics_match_seva_convention():
    # Seva's get_default_intrinsics: focal_x = 0.5 / tan(fov / 2) normalised by the width when
    # W >= H, focal_y = focal_x * W / H normalised by the height: one pixel focal length.
    fov = np.deg2rad(54.0)
    for w, h in ((576, 576), (256, 192), (192, 256)):
        K = intrinsics_from_fov(54.0, w, h)
        if w >= h:
            fx_norm = 0.5 / np.tan(fov / 2)
            expected = (fx_norm * w, fx_norm * (w / h) * h)
        else:
            fy_norm = 0.5 / np.tan(fov / 2)
            expected = (fy_norm / (w / h) * w, fy_norm * h)
        np.testing.assert_allclose((K[0, 0], K[1, 1]), expected, rtol=1e-12)
        np.testing.assert_allclose(K[:2, 2], (w / 2, h / 2))
        assert fov_from_intrinsics(K, w, h) == pytest.approx(54.0)


def test_look_at_axes_follow_opencv():
    c2w = look_at_c2w(EYE, TARGET)
    right, down, forward = c2w[:3, 0], c2w[:3, 1], c2w[:3, 2]
    np.testing.assert_allclose(forward, (TARGET - EYE) / np.linalg.norm(TARGET - EYE))
    assert abs(right[2]) < 1e-12  # horizon stays level
    assert down[2] < 0  # image y points down in the world
    np.testing.assert_allclose(np.cross(right, down), forward, atol=1e-12)
    cam = look_at_camera(EYE, TARGET, 64, 48)
    uv, z = cam.project(TARGET[None])
    np.testing.assert_allclose(uv[0], (32, 24), atol=1e-9)
    with pytest.raises(ValueError, match="parallel"):
        look_at_c2w((0, 0, 2.0), (0, 0, 0.0))


@pytest.mark.parametrize("preset", CAMERA_PRESETS)
def test_every_preset_starts_at_the_input_view(preset):
    cam = look_at_camera(EYE, TARGET, 64, 48)
    path = camera_path(preset, 9, cam, TARGET, up=(0, 0, 1))
    assert len(path) == 9 and (path.width, path.height) == (64, 48)
    np.testing.assert_array_equal(path.c2w[0], cam.c2w[0])
    np.testing.assert_allclose(path.K[0], cam.K[0])
    if preset not in ("zoom-in", "zoom-out"):
        assert np.linalg.norm(path.centers[-1] - path.centers[0]) > 0.05  # it moves
    if preset != "spiral":  # the spiral looks at a focus point on the input's axis, as Seva's
        uv, z = path.project(TARGET[None].repeat(1, 0), index=5)
        np.testing.assert_allclose(uv[0], (32, 24), atol=1e-6)


def test_orbit_geometry():
    cam = look_at_camera(EYE, TARGET, 64, 48)
    path = camera_path("orbit", 8, cam, TARGET, up=(0, 0, 1))
    rel = path.centers - TARGET
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), np.linalg.norm(EYE - TARGET))
    np.testing.assert_allclose(path.centers[:, 2], EYE[2])
    angles = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    np.testing.assert_allclose(np.diff(angles), 2 * np.pi / 8)  # 360 degrees, endpoint excluded


def test_zoom_changes_focal_only():
    cam = look_at_camera(EYE, TARGET, 64, 48)
    path = camera_path("zoom-in", 5, cam, TARGET, up=(0, 0, 1))
    np.testing.assert_allclose(path.centers, np.repeat(EYE[None], 5, 0))
    assert np.all(np.diff(path.K[:, 0, 0]) > 0)
    assert fov_from_intrinsics(path.K[-1], 64, 48) == pytest.approx(0.28 * 54.0)


def test_bad_paths():
    cam = look_at_camera(EYE, TARGET, 64, 48)
    with pytest.raises(ValueError, match="n_frames >= 1"):
        camera_path("orbit", 0, cam, TARGET)
    with pytest.raises(ValueError, match="valid presets: orbit"):
        camera_path("barrel-roll", 5, cam, TARGET)
