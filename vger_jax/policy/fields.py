"""Distance fields: one interface for the trained UDF and the analytic references.

A distance field is any pytree ``field`` that is callable as ``field(x)`` with ``x`` of
shape (..., 3) and returns the unsigned distance to the obstacle surfaces, shape (...).
Because the field is a pytree, ``jax.grad(loss)(field)`` differentiates with respect to its
parameters (sphere centres, radii, or the SIREN weights of a trained UDF) without any change
to the policy code.

The analytic fields here also expose ``signed(x)`` (negative inside the solid) so that
collision tests can tell inside from outside; their ``__call__`` is ``|signed(x)|``, the
quantity a UDF fitted to points sampled on the surface approximates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from vger_jax.numerics import safe_norm, safe_normalize


class DistanceField(Protocol):
    """Unsigned distance to obstacles: (..., 3) -> (...)."""

    def __call__(self, x: jax.Array) -> jax.Array: ...


class _Analytic:
    signed: Callable[[jax.Array], jax.Array]  # each shape defines it (an annotation only: no attribute)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jnp.abs(self.signed(x))


@struct.dataclass
class Sphere(_Analytic):
    """Solid ball. center (3,), radius ()."""

    center: jax.Array
    radius: jax.Array

    def signed(self, x: jax.Array) -> jax.Array:
        return safe_norm(x - jnp.asarray(self.center)) - self.radius


@struct.dataclass
class Box(_Analytic):
    """Solid axis-aligned box. center (3,), half_extents (3,) (exact Euclidean SDF)."""

    center: jax.Array
    half_extents: jax.Array

    def signed(self, x: jax.Array) -> jax.Array:
        q = jnp.abs(x - jnp.asarray(self.center)) - jnp.asarray(self.half_extents)
        outside = safe_norm(jnp.maximum(q, 0.0))
        inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
        return outside + inside


@struct.dataclass
class Capsule(_Analytic):
    """Solid capsule: all points within ``radius`` of the segment a-b. a, b (3,), radius ()."""

    a: jax.Array
    b: jax.Array
    radius: jax.Array

    def signed(self, x: jax.Array) -> jax.Array:
        a, b = jnp.asarray(self.a), jnp.asarray(self.b)
        ab = b - a
        t = jnp.clip(jnp.sum((x - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab), 1e-30), 0.0, 1.0)
        closest = a + t[..., None] * ab
        return safe_norm(x - closest) - self.radius


@struct.dataclass
class Cylinder(_Analytic):
    """Solid capped cylinder: axis segment a-b (3,) each, radius () (exact Euclidean SDF)."""

    a: jax.Array
    b: jax.Array
    radius: jax.Array

    def signed(self, x: jax.Array) -> jax.Array:
        a, b = jnp.asarray(self.a), jnp.asarray(self.b)
        axis, length = safe_normalize(b - a)
        along = jnp.sum((x - a) * axis, -1)
        radial = safe_norm(x - a - along[..., None] * axis)
        # In (radial, axial) coordinates the solid is a 2-D rectangle, whose exact SDF is
        # |max(q, 0)| + min(max(q), 0) with q the offsets past its half-extents.
        q = jnp.stack([radial - self.radius, jnp.abs(along - 0.5 * length) - 0.5 * length], -1)
        return safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q, axis=-1), 0.0)


@struct.dataclass
class Plane(_Analytic):
    """Half-space {x : n·x <= offset} (solid below the plane). normal (3,), offset ()."""

    normal: jax.Array
    offset: jax.Array

    def signed(self, x: jax.Array) -> jax.Array:
        n = jnp.asarray(self.normal)
        n = n / safe_norm(n)
        return jnp.sum(x * n, -1) - self.offset


@struct.dataclass
class Union(_Analytic):
    """Union of solids: signed distance is the minimum (exact outside every solid)."""

    parts: tuple

    def signed(self, x: jax.Array) -> jax.Array:
        return jnp.min(jnp.stack([p.signed(x) for p in self.parts], axis=0), axis=0)


@struct.dataclass
class PointCloudDistance:
    """Exact unsigned distance to a finite point set. points (N, 3).

    The reference a trained UDF approximates (its regression target). Distances are taken
    from direct differences, not the ||q||^2 - 2 q.p + ||p||^2 expansion, which in float32
    loses the small distances that matter most (PAPER_NOTES §5). Cost O(N) per query, so it
    suits evaluation of trajectories, not training; there is no ``signed`` (points have no
    inside).
    """

    points: jax.Array

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        flat = x.reshape(-1, 3)
        nearest = jax.lax.map(lambda q: jnp.min(safe_norm(q - self.points)), flat, batch_size=256)
        return nearest.reshape(x.shape[:-1])


@struct.dataclass
class FramedField:
    """A field that stores its normalisation, as a trained ``UDF`` does: ``field`` is given in
    the normalised frame x_n = (x - center) / scale, and ``__call__`` takes world points
    (..., 3) and returns world distances scale * field(x_n). ``signed`` when ``field`` has it.
    A policy built with ``PolicyConfig(frame="field")`` applies its constants in that frame.
    """

    field: Any  # a DistanceField in the normalised frame, with ``signed`` when signed
    center: jax.Array
    scale: jax.Array

    def normalized(self, xn: jax.Array) -> jax.Array:
        return self.field(xn)

    def _xn(self, x: jax.Array) -> jax.Array:
        return (x - jnp.asarray(self.center, x.dtype)) / jnp.asarray(self.scale, x.dtype)

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.asarray(self.scale, x.dtype) * self.field(self._xn(x))

    def signed(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.asarray(self.scale, x.dtype) * self.field.signed(self._xn(x))


def framed_field(field, center, scale) -> FramedField:
    """``FramedField(field, center (3,), scale ())``: ``field`` of normalised points seen in
    the world frame x = center + scale * x_n."""
    if not float(scale) > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    return FramedField(field, _float_array(center), _float_array(scale))


def union(*parts: _Analytic | Sequence[_Analytic]) -> Union:
    """``union(a, b, c)`` or ``union([a, b, c])``."""
    if len(parts) == 1 and isinstance(parts[0], (list, tuple)):
        parts = tuple(parts[0])
    if not parts:
        raise ValueError("union() needs at least one field")
    return Union(parts=tuple(parts))


def _float_array(value) -> jax.Array:
    """``value`` as an array of jax's default float type (float64 when x64 is on), so an
    analytic field built inside an x64 test is float64 and finite differences stay exact."""
    value = jnp.asarray(value)
    return value if jnp.issubdtype(value.dtype, jnp.floating) else value.astype(jnp.result_type(float))


def sphere(center, radius) -> Sphere:
    return Sphere(_float_array(center), _float_array(radius))


def box(center, half_extents) -> Box:
    return Box(_float_array(center), _float_array(half_extents))


def capsule(a, b, radius) -> Capsule:
    return Capsule(_float_array(a), _float_array(b), _float_array(radius))


def cylinder(a, b, radius) -> Cylinder:
    return Cylinder(_float_array(a), _float_array(b), _float_array(radius))


def plane(normal, offset) -> Plane:
    return Plane(_float_array(normal), _float_array(offset))


def point_cloud_distance(points) -> PointCloudDistance:
    return PointCloudDistance(_float_array(points))
