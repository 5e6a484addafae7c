"""Numerically safe primitives shared by every stage (in the spirit of multinerf's math.py).

Each exists because the plain jnp version has a NaN or infinite gradient somewhere the
pipeline really goes: ``jnp.linalg.norm`` at 0 (points exactly on a surface, zero
gradients), division by a vanishing norm, and exp/power blow-ups in the metric.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False, eps: float = 1e-12) -> jax.Array:
    """Euclidean norm whose gradient is finite (zero) at x = 0.

    ``jnp.linalg.norm`` differentiates to 0/0 = NaN at the origin. The value is exact for
    |x| > eps (no epsilon is added) and 0 below it.
    """
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    positive = sq > eps * eps
    safe_sq = jnp.where(positive, sq, 1.0)
    # Below eps the true norm is < eps; returning 0 there keeps the gradient at 0 instead
    # of sqrt's infinite slope (a where() over sqrt(0) would still propagate NaN).
    return jnp.where(positive, jnp.sqrt(safe_sq), 0.0)


def safe_normalize(x: jax.Array, axis: int = -1, eps: float = 1e-12) -> tuple[jax.Array, jax.Array]:
    """Returns (x / |x|, |x|); the direction is 0 where |x| <= eps (never NaN)."""
    n = safe_norm(x, axis=axis, keepdims=True, eps=eps)
    ok = n > eps
    u = jnp.where(ok, x / jnp.where(ok, n, 1.0), 0.0)
    return u, jnp.squeeze(n, axis=axis)


# --- fast float32 sine/cosine ---------------------------------------------------------
# XLA's CPU sin/cos take ~7 ns an element (numpy: under 1 ns), and a SIREN step evaluates
# them (and their derivatives) ~10⁷ times, so they dominated the fit on the CPU. These use
# Cody–Waite reduction by π (three-part constant) and an odd degree-11 polynomial on
# [−π/2, π/2]; absolute error < 2e-7 for |x| < 1e4 (tests/test_numerics.py). float64
# inputs take jnp.sin/jnp.cos, so x64 reference checks compare against the exact functions.
_PI_A = 3.140625
_PI_B = 0.0009670257568359375
_PI_C = 6.278329571784980e-07
_INV_PI = 0.3183098861837907
_S3, _S5, _S7, _S9, _S11 = (
    -1.6666666641626524e-01,
    8.333329385889463e-03,
    -1.9840874255086768e-04,
    2.7525562205981906e-06,
    -2.3889859e-08,
)


def _sin_reduced(r: jax.Array) -> jax.Array:
    r2 = r * r
    p = _S11
    for c in (_S9, _S7, _S5, _S3):
        p = p * r2 + c
    return r + r * r2 * p


def _reduce(x: jax.Array, k: jax.Array) -> jax.Array:
    return ((x - k * _PI_A) - k * _PI_B) - k * _PI_C


def _parity_sign(k: jax.Array) -> jax.Array:
    return 1.0 - 2.0 * (k - 2.0 * jnp.floor(0.5 * k))


@jax.custom_jvp
def fast_sin(x: jax.Array) -> jax.Array:
    """sin(x); fast polynomial for float32, jnp.sin otherwise. Differentiable to any order."""
    if x.dtype != jnp.float32:
        return jnp.sin(x)
    k = jnp.round(x * _INV_PI)
    return _parity_sign(k) * _sin_reduced(_reduce(x, k))


@jax.custom_jvp
def fast_cos(x: jax.Array) -> jax.Array:
    """cos(x); fast polynomial for float32, jnp.cos otherwise. Differentiable to any order."""
    if x.dtype != jnp.float32:
        return jnp.cos(x)
    k = jnp.floor(x * _INV_PI)  # x = (k + ½)π + r with |r| <= π/2
    r = _reduce(x, k + 0.5)
    return -_parity_sign(k) * _sin_reduced(r)


@fast_sin.defjvp
def _fast_sin_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return fast_sin(x), fast_cos(x) * t


@fast_cos.defjvp
def _fast_cos_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return fast_cos(x), -fast_sin(x) * t


def concrete(x) -> np.ndarray | None:
    """``x`` as a NumPy array, or None when it is a tracer (its values are not known yet):
    lets an entry point validate concrete arguments and skip the check under ``jit``/``grad``."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
