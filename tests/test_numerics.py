"""Safe primitives: exact values where defined, finite gradients where jnp's are not."""

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.numerics import fast_cos, fast_sin, safe_norm, safe_normalize

FAST_TRIG_ATOL = 2e-7  # float32 polynomial vs float64 numpy, |x| < 1e4


def test_fast_trig_matches_numpy_float64():
    x = np.concatenate([np.linspace(-1e4, 1e4, 400_001), np.linspace(-60, 60, 200_001)]).astype(np.float32)
    xd = x.astype(np.float64)
    assert np.abs(np.asarray(jax.jit(fast_sin)(x)) - np.sin(xd)).max() < FAST_TRIG_ATOL
    assert np.abs(np.asarray(jax.jit(fast_cos)(x)) - np.cos(xd)).max() < FAST_TRIG_ATOL


def test_fast_trig_derivatives_to_second_order():
    x = jnp.linspace(-30.0, 30.0, 1001, dtype=jnp.float32)
    d1 = jax.vmap(jax.grad(fast_sin))(x)
    d2 = jax.vmap(jax.grad(jax.grad(fast_sin)))(x)
    xd = np.asarray(x, np.float64)
    assert np.abs(np.asarray(d1) - np.cos(xd)).max() < FAST_TRIG_ATOL
    assert np.abs(np.asarray(d2) + np.sin(xd)).max() < FAST_TRIG_ATOL


def test_fast_trig_is_exact_in_float64(x64):
    x = jnp.linspace(-100.0, 100.0, 1001, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(fast_sin(x)), np.sin(np.asarray(x)))
    np.testing.assert_array_equal(np.asarray(fast_cos(x)), np.cos(np.asarray(x)))


def test_safe_norm_value_and_gradient_at_zero():
    x = jnp.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(safe_norm(x)), [5.0, 0.0])
    g = jax.vmap(jax.grad(safe_norm))(x)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g[0]), [0.6, 0.8, 0.0], rtol=1e-6)
    # the trap this guards against
    assert np.isnan(np.asarray(jax.grad(jnp.linalg.norm)(jnp.zeros(3)))).any()


def test_safe_normalize_zero_vector_gives_zero_direction():
    u, n = safe_normalize(jnp.zeros((2, 3)))
    assert np.all(np.asarray(u) == 0) and np.all(np.asarray(n) == 0)
    g = jax.grad(lambda v: safe_normalize(v)[0].sum())(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))
