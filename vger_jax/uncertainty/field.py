"""The uncertainty field u(x) and the inflated distance f_eff(x) = f(x) - r u(x).

Choice: a closed form, not a learned one. u(x) is the Nadaraya-Watson regression of the
per-point u_i with a Gaussian kernel of width h (``bandwidth``),

    u(x) = sum_i softmax_i(-|x - p_i|^2 / (2 h^2)) u_i,

over N points (brute force, O(N) per query, as ``PointCloudDistance``). It is exact for the
points it is given (no training, nothing to converge), smooth and differentiable in x, a
convex combination of the u_i (so in [0, 1], and identically 0 when every u_i is 0), and the
softmax form never divides by an underflowed kernel sum: far from every point it tends to the
nearest point's u_i instead of 0/0. Where the points are dense its gradient is about
max|u_i - u_j| / h, so h sets how sharply the inflation may turn the policy's normal
direction (grad f - r grad u): r <= h keeps r |grad u| below |grad f| = 1 there.

Alternatives, not implemented here:
* a second SIREN head (or a second small SIREN) regressing u_i at the surface points, trained
  with the UDF: constant cost per query instead of O(N), but a fit with its own errors,
  and the head's value off the surface is unconstrained unless queries teach it;
* confidence-weighted UDF fitting (weight L_fit and L_surf by 1 - u_i): makes uncertain
  points pull less on the zero level set, but cannot move the blocking distance, which is
  what keeps a policy off geometry that may really be elsewhere;
* a visibility field of the input camera (inside its frustum and in front of its depth map:
  seen, u = 0; else unseen): needs the input view's depth, and says nothing about the
  confidence of points that are seen;
* a metric whose blow-up distance grows with u (f_eff = f / (1 + gamma u)): leaves the
  zero set where it is, so geometry displaced outwards is still entered.

``InflatedField(field, uncertainty, radius)`` is itself a distance-field pytree, so
``make_policy``, ``rollout``, ``jax.grad`` and the arm take it unchanged; radius 0 (or
u = 0) computes f - 0 = f and gives bit-identical rollouts (tests/test_uncertainty.py).
f_eff may be negative inside the inflated zone; the policy treats f <= 0 as on the surface
(``policy.metric.blow_up_logit``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.uncertainty.points import UncertaintyConfig

# Queries per lax.map batch of the kernel (bounds the (batch, N) intermediate).
_QUERY_BATCH = 256


@struct.dataclass
class KernelUncertainty:
    """u(x) = sum_i softmax_i(-|x - p_i|^2 / (2 h^2)) u_i.

    points: (N, 3) in the frame of the queries; values: (N,) u_i in [0, 1]; bandwidth: ()
    h in the same units. ``__call__``: x (..., 3) -> u (...).
    """

    points: jax.Array
    values: jax.Array
    bandwidth: jax.Array

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        flat = x.reshape(-1, 3)
        scale = 1.0 / (2.0 * self.bandwidth * self.bandwidth)

        def one(q):
            # Direct differences, not |q|^2 - 2 q.p + |p|^2, which loses the small distances
            # that set the weights in float32.
            d2 = jnp.sum((q - self.points) ** 2, -1)
            return jnp.sum(jax.nn.softmax(-d2 * scale) * self.values)

        return jax.lax.map(one, flat, batch_size=_QUERY_BATCH).reshape(x.shape[:-1])


@struct.dataclass
class ConstantUncertainty:
    """u(x) = value everywhere: with ``inflate`` a uniform safety margin r x value, the
    control an uncertainty field must beat. value: () in [0, 1]."""

    value: jax.Array

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.broadcast_to(self.value.astype(x.dtype), x.shape[:-1])


@struct.dataclass
class InflatedField:
    """f_eff(x) = field(x) - radius * uncertainty(x): the distance the policy sees.

    field: any distance-field pytree (..., 3) -> (...); uncertainty: a field (..., 3) ->
    (...) in [0, 1] (e.g. ``KernelUncertainty``); radius: () how far, in the field's units,
    fully uncertain geometry is pushed out. It has no ``signed``: collision checks must use
    the true geometry, not the inflated one.
    """

    field: Any
    uncertainty: Any
    radius: jax.Array

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        f = self.field(x)
        return f - self.radius.astype(f.dtype) * self.uncertainty(x).astype(f.dtype)


def _float(value, dtype=None) -> jax.Array:
    value = jnp.asarray(value)
    if dtype is not None:
        return value.astype(dtype)
    return value if jnp.issubdtype(value.dtype, jnp.floating) else value.astype(jnp.result_type(float))


def uncertainty_field(points, u, bandwidth: float = 0.1) -> KernelUncertainty:
    """The field u(x) of per-point uncertainties: points (N, 3), u (N,) in [0, 1], bandwidth
    h > 0 in the points' units (default 0.1: for the [-1, 1] frame the policy runs in).

    Raises ValueError on mismatched shapes, u outside [0, 1] or a bad bandwidth.
    """
    p = np.asarray(points)
    v = np.asarray(u)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"uncertainty_field: points must have shape (N, 3) with N >= 1, got {p.shape}")
    if v.shape != (len(p),):
        raise ValueError(f"uncertainty_field: need one u per point, shape ({len(p)},), got {v.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("uncertainty_field: points and u must be finite")
    if v.min() < 0.0 or v.max() > 1.0:
        raise ValueError(f"uncertainty_field: u must lie in [0, 1], got [{v.min():.4g}, {v.max():.4g}]")
    if not (np.isfinite(bandwidth) and bandwidth > 0):
        raise ValueError(f"uncertainty_field: bandwidth must be finite and > 0, got {bandwidth}")
    pts = _float(p)
    return KernelUncertainty(points=pts, values=_float(v, pts.dtype), bandwidth=_float(bandwidth, pts.dtype))


def constant_uncertainty(value: float = 1.0) -> ConstantUncertainty:
    """u(x) = ``value`` in [0, 1] everywhere (a uniform margin once inflated)."""
    if not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"constant_uncertainty: value must lie in [0, 1], got {value}")
    return ConstantUncertainty(_float(float(value)))


def inflate(field: Any, u_field: Any, radius) -> InflatedField:
    """``InflatedField(field, u_field, radius)``: the policy's f_eff = f - r u(x).

    radius: r >= 0 in the field's units (a traced value is allowed, so ``jax.grad`` reaches
    it); r = 0 is the paper's policy.
    """
    if not callable(field):
        raise TypeError(f"inflate: field must be callable as field(x), got {type(field).__name__}")
    if not callable(u_field):
        raise TypeError(f"inflate: the uncertainty field must be callable as u(x), got {type(u_field).__name__}")
    r = _float(radius)
    if r.shape != ():
        raise ValueError(f"inflate: radius must be a scalar, got shape {r.shape}")
    try:
        concrete = float(r)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        concrete = None
    if concrete is not None and not (np.isfinite(concrete) and concrete >= 0):
        raise ValueError(f"inflate: radius must be finite and >= 0, got {concrete}")
    return InflatedField(field=field, uncertainty=u_field, radius=r)


def uncertainty_aware_field(
    field: Any, points, u, config=None, *, scale: float = 1.0, max_points: int | None = 2000, seed: int = 0
) -> Any:
    """The pipeline hook: the field the policy should use, given per-point uncertainty.

    field: the distance field (e.g. a loaded ``UDF``, in its user units); points (N, 3) and
    u (N,): the points with their uncertainty, in the same units (``load_point_uncertainty``);
    config: an ``UncertaintyConfig`` whose ``radius`` and ``bandwidth`` are in normalised
    units; scale: user units per normalised unit (``UDF.scale``; 1 for a field that runs in
    the [-1, 1] frame). At most ``max_points`` points (uniform, seeded) carry u(x).

    radius 0 returns ``field`` itself: the paper's policy, untouched.
    """
    config = config or UncertaintyConfig()
    if config.radius == 0.0:
        return field
    points, u = np.asarray(points), np.asarray(u)
    if max_points is not None and len(points) > max_points:
        pick = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
        points, u = points[pick], u[pick]
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"uncertainty_aware_field: scale must be finite and > 0, got {scale}")
    return inflate(field, uncertainty_field(points, u, config.bandwidth * scale), config.radius * scale)
