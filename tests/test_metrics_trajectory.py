"""Trajectory metrics: discrete Fréchet against similaritymeasures (unequal lengths, padded
batches under vmap), normalised DFD, clearance / collision with signed fields, success,
path length and jerk against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import similaritymeasures

from vger_jax.metrics.trajectory import (
    clearance,
    collision,
    discrete_frechet,
    goal_reached,
    mean_squared_jerk,
    normalized_frechet,
    path_length,
    success,
)
from vger_jax.policy import point_cloud_distance, sphere

FRECHET_ATOL = 1e-12  # float64 vs similaritymeasures (same recurrence, exact max/min)
FRECHET_F32_ATOL = 1e-5  # float32 distances


def _curve(rng, n):
    return np.cumsum(rng.normal(size=(n, 3)), 0)


@pytest.mark.parametrize("n, m", [(1, 1), (1, 7), (9, 1), (17, 5), (40, 63)])
def test_frechet_matches_similaritymeasures(x64, rng, n, m):
    for _ in range(3):
        p, q = _curve(rng, n), _curve(rng, m)
        reference = similaritymeasures.frechet_dist(p, q)
        assert float(discrete_frechet(p, q)) == pytest.approx(reference, abs=FRECHET_ATOL)
        assert float(discrete_frechet(q, p)) == pytest.approx(reference, abs=FRECHET_ATOL)


def test_frechet_padded_batch_under_vmap(rng):
    n_max, m_max, batch = 30, 25, 12
    lengths_p = rng.integers(1, n_max + 1, batch)
    lengths_q = rng.integers(1, m_max + 1, batch)
    P = rng.normal(size=(batch, n_max, 3))
    Q = rng.normal(size=(batch, m_max, 3))
    values = jax.jit(jax.vmap(discrete_frechet))(
        jnp.asarray(P, jnp.float32), jnp.asarray(Q, jnp.float32), lengths_p, lengths_q
    )
    expected = [similaritymeasures.frechet_dist(P[b, : lengths_p[b]], Q[b, : lengths_q[b]]) for b in range(batch)]
    np.testing.assert_allclose(values, expected, atol=FRECHET_F32_ATOL)


def test_frechet_basic_properties(x64):
    p = jnp.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert float(discrete_frechet(p, p)) == 0.0
    assert float(discrete_frechet(p, p + jnp.array([0.0, 0.5, 0.0]))) == pytest.approx(0.5)
    # Time reparametrisation (repeated points) does not change the distance.
    assert float(discrete_frechet(p, jnp.repeat(p, 3, axis=0))) == 0.0
    assert float(normalized_frechet(p, p + jnp.array([0.0, 0.5, 0.0]), p[0], p[-1])) == pytest.approx(0.25)
    assert np.isinf(float(normalized_frechet(p, p + 1.0, p[0], p[0])))  # zero-length task is not "perfect"
    g = jax.grad(lambda q: discrete_frechet(p, q))(p + jnp.array([0.0, 0.5, 0.0]))
    assert np.all(np.isfinite(np.asarray(g)))
    with pytest.raises(ValueError):
        discrete_frechet(jnp.zeros((0, 3)), p)
    with pytest.raises(ValueError):
        discrete_frechet(jnp.zeros((3, 2)), p)


def test_clearance_collision_success(x64):
    obstacle = sphere([0.0, 0.0, 0.0], 0.5)
    cloud = point_cloud_distance(np.array([[0.0, 0.0, 0.0]]))
    t = jnp.linspace(0.0, 1.0, 101)[:, None]
    through = jnp.array([-1.0, 0.0, 0.0]) + t * jnp.array([2.0, 0.0, 0.0])  # straight through the centre
    around = jnp.stack(
        [jnp.cos(jnp.pi * (1 - t[:, 0])), jnp.sin(jnp.pi * (1 - t[:, 0])), 0 * t[:, 0]], -1
    )  # unit half circle
    trajs = jnp.stack([through, around])
    goal = jnp.array([1.0, 0.0, 0.0])

    @jax.jit
    def metrics(trajs):
        return {
            "signed": clearance(trajs, obstacle),
            "unsigned": clearance(trajs, obstacle, signed=False),
            "collide_thin": collision(trajs, obstacle, robot_radius=0.1),
            "collide_fat": collision(trajs, obstacle, robot_radius=0.6),
            "reached": goal_reached(trajs, goal, 1e-6),
            "success": success(trajs, goal, obstacle, tolerance=1e-6, robot_radius=0.05),
            "cloud": clearance(trajs, cloud),
        }

    m = metrics(trajs)
    np.testing.assert_allclose(m["signed"], [-0.5, 0.5], atol=1e-12)
    # Unsigned: deep inside the ball the distance is large again, so it misses the collision.
    np.testing.assert_allclose(m["unsigned"], [0.0, 0.5], atol=1e-12)
    np.testing.assert_array_equal(m["collide_thin"], [True, False])
    np.testing.assert_array_equal(m["collide_fat"], [True, True])
    np.testing.assert_array_equal(m["reached"], [True, True])
    np.testing.assert_array_equal(m["success"], [False, True])
    np.testing.assert_allclose(m["cloud"], [0.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="signed"):
        clearance(trajs, cloud, signed=True)


def test_path_length_and_jerk_closed_forms(x64):
    dt = 0.01
    t = jnp.arange(200) * dt
    line = jnp.stack([t, 2 * t, 0 * t], -1)
    assert float(path_length(line)) == pytest.approx(np.sqrt(5.0) * float(t[-1]), rel=1e-12)
    assert float(mean_squared_jerk(line, dt)) == pytest.approx(0.0, abs=1e-12)
    cubic = jnp.stack([t**3, 0 * t, 0 * t], -1)  # x''' = 6 exactly (third differences are exact for cubics)
    assert float(mean_squared_jerk(cubic, dt)) == pytest.approx(36.0, rel=1e-6)
    assert mean_squared_jerk(jnp.stack([cubic, line]), dt).shape == (2,)
    with pytest.raises(ValueError):
        mean_squared_jerk(line[:3], dt)
