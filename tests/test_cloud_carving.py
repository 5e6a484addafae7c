"""Free-space carving of multi-view organised scans (vger_jax.cloud.carving) and its place in
prepare_cloud / the quick preset."""

from __future__ import annotations

import numpy as np
import pytest

from vger_jax.cloud import CloudError, PointCloud, prepare_cloud
from vger_jax.cloud.carving import PROJECTION_MAX_RESIDUAL_PX, fit_view_projection, free_space_keep

FOCAL = 60.0
H, W = 48, 64


def _look_at(eye, target):
    """c2w rotation (columns: x right, y down, z forward) of a camera at eye looking at target."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _view(eye, target, depth_of):
    """(H, W, 3) world points of a pinhole camera (focal FOCAL, principal point at the centre)
    at eye looking at target; depth_of(rays_world (H, W, 3), eye) -> z-depth (H, W)."""
    R = _look_at(np.asarray(eye, float), target)
    v, u = np.mgrid[0:H, 0:W]
    rays_cam = np.stack([(u - W / 2) / FOCAL, (v - H / 2) / FOCAL, np.ones((H, W))], axis=-1)
    rays = rays_cam @ R.T  # world directions with camera-z component 1
    z = depth_of(rays, np.asarray(eye, float))
    return np.asarray(eye, float) + z[..., None] * rays


def _wall_and_plate(rays, eye):
    """z-depth to the nearer of a wall (world z = 3) and a plate (world z = 2, x < 0)."""
    t_wall = (3.0 - eye[2]) / rays[..., 2]
    t_plate = (2.0 - eye[2]) / rays[..., 2]
    on_plate = (eye[0] + t_plate * rays[..., 0]) < 0.0
    return np.where(on_plate & (t_plate > 0), t_plate, t_wall)


def _two_views():
    a = _view([0.0, 0.0, 0.0], [0.0, 0.0, 3.0], _wall_and_plate)
    b = _view([0.4, 0.1, 0.2], [0.0, 0.0, 3.0], _wall_and_plate)
    return np.stack([a, b])


def _planted(views):
    """A copy of ``views`` with one flying point in view 0: pixel (10, 50) moved 40 % nearer along
    its ray, in front of the wall that view 1 sees behind it."""
    planted = views.copy()
    planted[0, 10, 50] = 0.6 * planted[0, 10, 50]
    return planted


def test_projection_fit_recovers_a_pinhole_view_and_refuses_a_shuffled_one(rng):
    views = _two_views()
    fit = fit_view_projection(views[1])
    assert fit is not None
    P, residual = fit
    assert residual < 1e-4  # exact points on their rays: the DLT is exact up to rounding
    X = views[1].reshape(-1, 3)
    w = np.c_[X, np.ones(len(X))] @ P[2]
    assert np.all(w > 0)  # the view's own points are in front of it
    shuffled = views[1].reshape(-1, 3)[rng.permutation(H * W)].reshape(H, W, 3)
    bad = fit_view_projection(shuffled)
    assert bad is not None and bad[1] > PROJECTION_MAX_RESIDUAL_PX
    assert fit_view_projection(np.full((H, W, 3), np.nan)) is None  # no pixels: no fit


def test_carving_drops_a_point_another_view_saw_through_and_no_real_point():
    views = _two_views()
    keep, report = free_space_keep(views, margin=0.05)
    assert report["views_used"] == [0, 1] and report["n_carved"] == 0  # real surfaces, edges included
    assert keep.all()
    planted = _planted(views)
    keep, report = free_space_keep(planted, margin=0.05)
    assert report["n_carved"] == 1 and not keep[0, 10, 50]


def test_carving_keeps_what_no_other_view_saw_and_needs_two_usable_views(rng):
    views = _two_views()
    planted = _planted(views)
    planted[1] = np.nan  # view 1 saw nothing: it cannot carve
    planted[1, :4, :4] = views[1, :4, :4]  # a few pixels: too few for a projection
    keep, report = free_space_keep(planted, margin=0.05)
    assert report["views_used"] == [0] and report["n_carved"] == 0 and keep[0, 10, 50]
    shuffled = _planted(views)
    shuffled[1] = views[1].reshape(-1, 3)[rng.permutation(H * W)].reshape(H, W, 3)
    _, report = free_space_keep(shuffled, margin=0.05)
    assert report["views_used"] == [0] and report["n_carved"] == 0  # not a view: not used


def test_a_window_with_no_return_does_not_carve():
    views = _two_views()
    planted = _planted(views)
    _, report = free_space_keep(planted, margin=0.05)
    assert report["n_carved"] == 1
    # view 1's pixels around where the planted point projects have no return: unknown space
    P = fit_view_projection(views[1])[0]  # pyright: ignore[reportOptionalSubscript]
    x = np.r_[planted[0, 10, 50], 1.0] @ P.T
    col, row = int(round(x[0] / x[2])), int(round(x[1] / x[2]))
    holed = planted.copy()
    holed[1, row, col] = np.nan
    keep, report = free_space_keep(holed, margin=0.05)
    assert report["n_carved"] == 0 and keep[0, 10, 50]


def test_bad_carving_input_is_named():
    with pytest.raises(CloudError, match="free-space carving.*margin"):
        free_space_keep(_two_views(), margin=1.5)
    with pytest.raises(CloudError, match="free-space carving.*grid"):
        free_space_keep(np.zeros((H, W, 3)), margin=0.05)
    with pytest.raises(CloudError, match="free-space carving.*shape"):
        free_space_keep(_two_views(), margin=0.05, points=np.zeros((1, H, W, 3)))


def test_prepare_cloud_carves_multi_view_scans_only():
    views = _two_views()
    planted = _planted(views)
    cloud = PointCloud(points=planted.reshape(-1, 3).astype(np.float32), grid=(H, W))
    out, _, report, rows = prepare_cloud(cloud, n_points=10**6, carve_margin=0.05, return_rows=True)
    planted_row = 10 * W + 50
    assert report["n_carved"] == 1 and planted_row not in rows and len(out) == 2 * H * W - 1
    single = PointCloud(points=planted[0].reshape(-1, 3).astype(np.float32), grid=(H, W))
    _, _, report = prepare_cloud(single, n_points=10**6, carve_margin=0.05)
    assert report["n_carved"] == 0 and report["carving"] is None  # one view cannot see through itself
    flat = PointCloud(points=planted.reshape(-1, 3).astype(np.float32))
    _, _, report = prepare_cloud(flat, n_points=10**6, carve_margin=0.05)
    assert report["carving"] is None  # no grid: no views


def test_quick_preset_carves_and_the_config_validates_the_margin():
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.train import prepare_points

    assert UDFConfig.quick().carve_margin == 0.05 and UDFConfig.paper().carve_margin is None
    with pytest.raises(ValueError, match="carve_margin"):
        UDFConfig(carve_margin=1.0)
    views = _two_views()
    planted = _planted(views)
    cloud = PointCloud(points=planted.reshape(-1, 3).astype(np.float32), grid=(H, W))
    prepared = prepare_points(cloud, UDFConfig.quick(n_points=500))
    carving = prepared.report["preprocessing"]["carving"]
    assert carving["views_used"] == [0, 1] and carving["n_carved"] == 1  # (the flying-pixel filter drops it too)
    assert 10 * W + 50 not in prepared.kept_rows
