"""Analytic distance fields: exact values against closed forms, finite gradients everywhere,
dtypes that follow jax's default (float64 under x64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.policy import box, capsule, cylinder, plane, point_cloud_distance, sphere, union

EXACT_ATOL = 1e-12  # float64 closed forms vs the fields


def test_sphere_box_capsule_plane_values(x64):
    x = jnp.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 0.5, 0.0], [3.0, 4.0, 0.0]])
    s = sphere([0.0, 0.0, 0.0], 1.0)
    np.testing.assert_allclose(s.signed(x), [-1.0, 1.0, np.sqrt(0.5) - 1.0, 4.0], atol=EXACT_ATOL)
    np.testing.assert_allclose(s(x), np.abs(s.signed(x)), atol=EXACT_ATOL)
    b = box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(b.signed(x), [-1.0, 1.0, -0.5, np.hypot(2.0, 3.0)], atol=EXACT_ATOL)
    c = capsule([0.0, 0.0, 0.0], [0.0, 0.0, 2.0], 0.5)
    np.testing.assert_allclose(
        c.signed(jnp.array([[1.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, 0.0, 1.0]])), [0.5, 0.5, -0.5], atol=EXACT_ATOL
    )
    p = plane([0.0, 0.0, 2.0], 0.5)  # normal is normalised: z <= 0.5 is solid
    np.testing.assert_allclose(p.signed(jnp.array([[0.0, 0.0, 1.5], [1.0, 2.0, 0.0]])), [1.0, -0.5], atol=EXACT_ATOL)


def test_cylinder_matches_closed_form(x64):
    cyl = cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 2.0], 0.5)
    x = jnp.array(
        [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 3.0], [1.0, 0.0, 3.0], [0.2, 0.0, 1.9], [0.0, 0.5, -0.5]]
    )
    np.testing.assert_allclose(cyl.signed(x), [-0.5, 0.5, 1.0, np.hypot(0.5, 1.0), -0.1, 0.5], atol=EXACT_ATOL)
    # An oblique axis gives the same distances after rotating the query points with it.
    axis = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    rot = np.linalg.qr(np.stack([axis, [1.0, 0, 0], [0, 1.0, 0]], 1))[0]
    rot = rot * np.sign(rot[:, 0] @ axis)
    z_to_axis = np.stack([rot[:, 1], rot[:, 2], rot[:, 0]], 1)  # maps e_z to axis
    oblique = cylinder([0.0, 0.0, 0.0], 2.0 * axis, 0.5)
    np.testing.assert_allclose(oblique.signed(x @ z_to_axis.T), cyl.signed(x), atol=1e-10)


def test_union_is_min_and_point_cloud_is_exact(x64, rng):
    u = union(sphere([0.0, 0.0, 0.0], 0.5), box([2.0, 0.0, 0.0], [0.5, 0.5, 0.5]))
    x = jnp.asarray(rng.uniform(-1.0, 3.0, (200, 3)))
    expected = np.minimum(np.linalg.norm(x, axis=-1) - 0.5, np.asarray(box([2.0, 0, 0], [0.5, 0.5, 0.5]).signed(x)))
    np.testing.assert_allclose(u.signed(x), expected, atol=EXACT_ATOL)
    points = rng.normal(size=(300, 3))
    cloud = point_cloud_distance(points)
    brute = np.linalg.norm(np.asarray(x)[:, None] - points[None], axis=-1).min(1)
    np.testing.assert_allclose(cloud(x), brute, atol=EXACT_ATOL)
    with pytest.raises(ValueError):
        union()


def test_constructors_follow_default_float_dtype(x64):
    assert sphere([0, 0, 0], 1).center.dtype == jnp.float64
    assert cylinder([0, 0, 0], [0, 0, 1], 1).radius.dtype == jnp.float64


def test_constructors_are_float32_by_default():
    assert sphere([0, 0, 0], 1).center.dtype == jnp.float32


@pytest.mark.parametrize(
    "field",
    [
        sphere([0.0, 0.0, 0.0], 0.5),
        box([0.0, 0.0, 0.0], [0.5, 0.5, 0.5]),
        capsule([0.0, 0.0, -0.5], [0.0, 0.0, 0.5], 0.5),
        cylinder([0.0, 0.0, -0.5], [0.0, 0.0, 0.5], 0.5),
        plane([0.0, 0.0, 1.0], 0.0),
    ],
    ids=["sphere", "box", "capsule", "cylinder", "plane"],
)
def test_gradients_finite_at_centre_surface_and_corners(field):
    x = jnp.array(
        [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.5], [0.5, 0.5, 0.5], [0.0, 0.0, -0.5], [3.0, 0.0, 0.0]]
    )
    g, h = jax.jit(lambda f, x: (jax.vmap(jax.grad(f))(x), jax.vmap(jax.hessian(f))(x)))(field, x)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.isfinite(np.asarray(h)))
