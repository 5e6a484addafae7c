"""The six synthetic scenes: names, exact geometry, meshes that match it, tasks in free space."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.cloud import Similarity
from vger_jax.scenes import SCENE_NAMES, NormalizedField, NormalizedSignedField, field_in_normalized_frame, get_scene
from vger_jax.scenes.primitives import MESH_TOLERANCE


def test_scene_names_follow_the_paper():
    assert SCENE_NAMES == ("bench", "garden", "table", "office", "stone", "cabinet")
    with pytest.raises(ValueError, match="valid scenes: bench, garden, table, office, stone, cabinet"):
        get_scene("kitchen")


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_scene_is_consistent(name):
    scene = get_scene(name)
    scene.check()  # starts, goals and the input camera in free space, inside the bounds
    assert 1.0 <= scene.extent <= 2.5  # metres
    assert len(scene.task_names) >= 2
    # The renderer's mesh and the policy's field are the same solid: mesh vertices lie on
    # the field's zero level set (up to tessellation), never deep inside or outside.
    vertices = np.asarray(scene.mesh().vertices)
    d = scene.signed_distance(vertices)
    assert np.all(d <= MESH_TOLERANCE)  # a vertex is never outside the solid
    on_surface = np.abs(d) <= MESH_TOLERANCE
    assert on_surface.mean() > 0.5  # the rest are buried in other parts (contacts, overlaps)


def test_reference_points_are_on_exposed_surfaces():
    scene = get_scene("table")
    pts = scene.reference_points(3000, seed=0)
    assert pts.shape == (3000, 3)
    assert np.abs(scene.signed_distance(pts)).max() < MESH_TOLERANCE
    assert np.all(pts[:, 2] >= -1e-3)  # nothing below the floor's top: not the slab's sides
    # A leg's foot stands on the floor: its bottom disc is a contact face, not ground truth.
    leg_bottom = (np.abs(pts[:, 2]) < 1e-4) & (np.hypot(pts[:, 0] - 0.44, pts[:, 1] - 0.26) < 0.029)
    assert not leg_bottom.any()
    np.testing.assert_array_equal(pts, scene.reference_points(3000, seed=0))  # seeded


def test_field_is_a_differentiable_pytree():
    scene = get_scene("cabinet")
    x = jnp.array([[0.0, -0.5, 0.5], [0.0, 0.1, 0.5]])
    d = jax.jit(lambda f, x: f.signed(x))(scene.field, x)
    np.testing.assert_allclose(d, [0.38, -0.22], atol=1e-5)  # 0.38 in front of the face; 0.22 inside
    g = jax.grad(lambda x: scene.field(x))(jnp.array([0.0, -0.5, 0.5]))
    np.testing.assert_allclose(g, [0.0, -1.0, 0.0], atol=1e-5)


def test_normalized_field_scales_distances():
    scene = get_scene("stone")
    sim = Similarity(center=np.array([0.1, 0.0, 0.5]), scale=2.0)
    fn = field_in_normalized_frame(scene.field, sim)
    assert isinstance(fn, NormalizedSignedField)
    world = np.array([[0.8, 0.3, 0.6]], np.float32)
    xn = sim.to_normalized(world)
    np.testing.assert_allclose(fn.signed(jnp.asarray(xn)), scene.signed_distance(world) / 2.0, rtol=1e-5)
    unsigned_only = field_in_normalized_frame(lambda x: jnp.linalg.norm(x, axis=-1), sim)
    assert isinstance(unsigned_only, NormalizedField) and not hasattr(unsigned_only, "signed")
