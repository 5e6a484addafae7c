"""The renderer against an independent reference: sphere tracing of the exact distance."""

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.host import look_at_camera
from vger_jax.scenes import get_scene, render_views
from vger_jax.scenes.primitives import MESH_TOLERANCE

W, H = 64, 48
# Sphere tracing stops within this distance of the surface; grazing rays converge slowly, so
# pixels whose trace did not get there within the step budget are left out of the comparison.
TRACE_TOLERANCE = 1e-4
DEPTH_TOLERANCE = 2e-3  # metres: tessellation sag seen along a (possibly oblique) ray


def _sphere_trace(field, origins, dirs, steps=400, far=10.0):
    """Ray parameter t of the first zero of ``field.signed`` along o + t d (d unit)."""

    def march(t, _):
        d = field.signed(origins + t[:, None] * dirs)
        return jnp.where(t < far, t + jnp.maximum(d, 0.0), t), None

    t, _ = jax.lax.scan(march, jnp.zeros(len(origins)), None, length=steps)
    residual = jnp.abs(field.signed(origins + t[:, None] * dirs))
    return np.asarray(t), np.asarray(residual)


def test_depth_matches_sphere_tracing():
    scene = get_scene("table")
    cam = scene.input_camera(W, H)
    views = render_views(scene, cam)
    origins, dirs = cam.pixel_rays(0)
    norm = np.linalg.norm(dirs, axis=-1)
    unit = (dirs / norm[..., None]).reshape(-1, 3)
    t, residual = _sphere_trace(
        scene.field, jnp.asarray(origins.reshape(-1, 3), jnp.float32), jnp.asarray(unit, jnp.float32)
    )
    converged = (residual < TRACE_TOLERANCE) & (t < 10.0)
    valid = views.valid[0].ravel()
    assert valid.mean() > 0.3
    # Where the tracer converged, the renderer hit; the traced depth is the rendered one.
    both = converged & valid
    assert both.sum() > 0.95 * valid.sum()
    traced_depth = t / norm.ravel()  # ray distance -> z-depth (dirs have camera z = 1)
    np.testing.assert_allclose(views.depth[0].ravel()[both], traced_depth[both], atol=DEPTH_TOLERANCE)
    # Rays the tracer sends to infinity miss in the render too.
    missed = t >= 10.0
    assert not np.any(valid & missed)


def test_hits_lie_on_the_surface_with_camera_facing_normals():
    scene = get_scene("garden")
    cams = scene.video_cameras(3, W, H)
    views = render_views(scene, cams)
    for i in range(3):
        pts, mask = views.points(i)
        assert np.abs(scene.signed_distance(pts)).max() < 5 * MESH_TOLERANCE
        n = views.normals[i][mask]
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
        _, dirs = cams.pixel_rays(i)
        assert np.all(np.sum(n * dirs[mask], axis=1) <= 1e-6)  # facing the camera
    assert views.rgb.dtype == np.uint8 and views.rgb.shape == (3, H, W, 3)
    again = render_views(scene, cams)
    np.testing.assert_array_equal(views.rgb, again.rgb)  # deterministic
    np.testing.assert_array_equal(views.depth, again.depth)


def test_camera_looking_away_sees_nothing():
    scene = get_scene("stone")
    sky = look_at_camera((0.0, -2.0, 1.0), (0.0, -6.0, 3.0), W, H)
    views = render_views(scene, sky)
    assert not views.valid.any() and np.all(views.part_index == -1) and np.all(views.depth == 0)
