"""A jitted eikonal solver: the signed distance |grad d| = 1 from the zero level set of phi on a
regular grid with per-axis spacing and blocked cells, in JAX (any device).

It is a drop-in for ``skfmm.distance(phi, dx, order)`` on a masked ``phi`` (what
``vger_jax.policy.guidance`` uses), computed without a heap so that it runs as one XLA program:

* Initialisation: scikit-fmm's. Cells where phi == 0 get 0. A cell whose unblocked axis
  neighbour has phi of the other sign borders the interface: per axis, the distance to the
  crossing by linear interpolation, d_a = dx_a phi / (phi - phi_n) (the nearer of the two
  neighbours), and d = (sum_a d_a^-2)^-1/2 over the axes that cross, signed like phi. These
  cells are fixed (frozen); every other unblocked cell starts at +inf.
* Iteration: the parallel (Jacobi) form of the Godunov upwind update, i.e. the fast
  iterative method's update applied to every cell at once: per axis the smaller of the two
  neighbours' |d| (t_a, coefficient c_a = 1 / dx_a^2), and |d| the root of
  sum_a c_a max(|d| - t_a, 0)^2 = 1 (sort the t_a, add axes while the root exceeds the next
  one). Distances are magnitudes on each side of the interface (a cell's neighbours on its
  own side; the frozen cells next to the interface hold the only values that cross it). It
  repeats, ``unroll`` updates per loop test, in ``lax.while_loop`` until the largest change
  of a sweep is <= ``tol`` (in units of the smallest spacing) or ``max_iter`` updates.
* ``order=1``: that update, whose fixed point is the fast-marching solution of first order
  (the same discrete equations as scikit-fmm ``order=1``). ``order=2`` (scikit-fmm's
  default): scikit-fmm's second-order upwind stencil where the next cell along the axis is
  known and not larger (t_a = (4 d_1 - d_2) / 3, c_a = 9 / (4 dx_a^2); a second neighbour
  across the interface counts with the sign of its side, as in scikit-fmm's signed values),
  and where d_1 - d_2 <= dx_a (a distance changes by at most one spacing per cell).
* Both orders iterate from +inf with each value the minimum of its old one and the update:
  the values decrease monotonically and are bounded below (t_a >= d_1 >= 0), so the loop
  ends at a fixed point (float rounding included: it stops when no value changes by more
  than tol). Measured (64^3, a wall): the second order takes about as many updates as the
  first. Iterating the second-order update without the minimum does not converge: on a 40^3
  cup grid an oscillation along the grid's edge grew to 180 cells' worth (the Jacobi form of
  the stencil amplifies an alternating mode by 5/3 per update); with the Lipschitz bound it
  stayed at 1.3 cells. Refining a converged first-order solution took twice the updates.

Differences from scikit-fmm, by construction (measured in tests/test_policy_eikonal.py):
the Jacobi update uses every known neighbour that is upwind (smaller), where fast marching
uses the frozen ones (the same set at the fixed point); scikit-fmm's second-order stencil
keeps the second neighbour of the other direction when the nearer neighbour is on the
opposite side (a quirk at ridges, not reproduced); where its quadratic has no real root
scikit-fmm leaves the value unchanged, here the axis set is reduced until it has one;
scikit-fmm's quadratic counts every frozen neighbour, also an interface cell that holds more
than the result (with anisotropic spacing), which the upwind update drops; the monotone
iteration can keep a value that a later, larger second-order update would have replaced
(fast marching computes each value once, from final ones).

Blocked cells (``blocked`` True, skfmm's mask) are never values and never neighbours; cells
that cannot be reached from the interface stay +inf (skfmm masks them). ``reached`` says
which cells have a distance. Cost per update: O(cells); updates needed: about the longest
shortest path in cells (a geodesic around obstacles), for either order.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

SECOND_ORDER_COEF = 9.0 / 4.0  # (3 / 2)^2: the second-order one-sided difference (3 d - 4 d_1 + d_2) / (2 dx)


def _shift(x: jax.Array, axis: int, offset: int, fill) -> jax.Array:
    """y[i] = x[i + offset] along ``axis`` (|offset| <= 2), ``fill`` outside the grid."""
    n = x.shape[axis]
    k = abs(offset)
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, k) if offset > 0 else (k, 0)
    padded = jnp.pad(x, pad, constant_values=fill)
    start = k if offset > 0 else 0
    return jax.lax.slice_in_dim(padded, start, start + n, axis=axis)


def _initial(phi: jax.Array, blocked: jax.Array, dx: Sequence):
    """scikit-fmm's frozen set: (magnitude (inf where unknown), frozen) from phi."""
    inf = jnp.asarray(jnp.inf, phi.dtype)
    zero = (phi == 0) & ~blocked
    dsum = jnp.zeros_like(phi)
    borders = jnp.zeros(phi.shape, bool)
    for axis in range(phi.ndim):
        nearest = jnp.full_like(phi, inf)
        for offset in (-1, 1):
            phi_n = _shift(phi, axis, offset, 0.0)
            ok = _shift(~blocked, axis, offset, False)
            cross = ok & (phi * phi_n < 0)
            denom = jnp.where(cross, phi - phi_n, 1.0)
            d = jnp.where(cross, dx[axis] * phi / denom, inf)
            nearest = jnp.minimum(nearest, d)
        has = jnp.isfinite(nearest)
        borders = borders | has
        dsum = dsum + jnp.where(has, 1.0 / jnp.where(has, nearest, 1.0) ** 2, 0.0)
    borders = borders & ~blocked & ~zero
    value = jnp.where(borders, 1.0 / jnp.sqrt(jnp.where(borders, dsum, 1.0)), inf)
    value = jnp.where(zero, 0.0, value)
    return value, borders | zero


def _godunov(t: list[jax.Array], c: list[jax.Array]) -> jax.Array:
    """The root u of sum_a c_a max(u - t_a, 0)^2 = 1 (t_a = inf: axis absent), elementwise."""
    # Sort the (t, c) pairs by t: a compare-exchange network (bubble sort; 3 exchanges in 3-D).
    t, c = list(t), list(c)
    n = len(t)
    for i in range(n):
        for j in range(n - 1 - i):
            swap = t[j] > t[j + 1]
            t[j], t[j + 1] = jnp.where(swap, t[j + 1], t[j]), jnp.where(swap, t[j], t[j + 1])
            c[j], c[j + 1] = jnp.where(swap, c[j + 1], c[j]), jnp.where(swap, c[j], c[j + 1])
    # Relative to the smallest t (u = t_0 + w): the sums stay of the order of a spacing, so
    # float32 loses no digits to cancellation in b^2 - a (q - 1) at distances of 100 cells.
    inf = jnp.asarray(jnp.inf, t[0].dtype)
    base = jnp.where(jnp.isfinite(t[0]), t[0], 0.0)
    a = b = q = jnp.zeros_like(t[0])
    w = jnp.full_like(t[0], inf)
    done = ~jnp.isfinite(t[0])  # no known neighbour: stays inf
    for k in range(n):
        finite = jnp.isfinite(t[k])
        tk = jnp.where(finite, t[k] - base, 0.0)
        ck = jnp.where(finite, c[k], 0.0)
        a, b, q = a + ck, b + ck * tk, q + ck * tk * tk
        disc = jnp.maximum(b * b - a * (q - 1.0), 0.0)
        root = (b + jnp.sqrt(disc)) / jnp.where(a > 0, a, 1.0)
        nxt = (t[k + 1] - base) if k + 1 < n else inf
        accept = ~done & finite & (root <= nxt)
        w = jnp.where(accept, root, w)
        done = done | accept | ~finite
    return base + w


def _update(value, side, frozen, blocked, dx, order: int):
    """One Jacobi update of every cell that is not frozen or blocked (magnitudes)."""
    inf = jnp.asarray(jnp.inf, value.dtype)
    t_axes, c_axes = [], []
    for axis in range(value.ndim):
        h2 = 1.0 / (dx[axis] * dx[axis])
        best_t = jnp.full_like(value, inf)
        best_c = jnp.full_like(value, h2)
        best_v1 = jnp.full_like(value, inf)
        for offset in (-1, 1):
            v1 = _shift(value, axis, offset, jnp.inf)
            if order == 2:
                v2 = _shift(value, axis, 2 * offset, jnp.inf)
                s2 = _shift(side, axis, 2 * offset, True)
                v2 = jnp.where(s2 == side, v2, -v2)  # across the interface: negative in this side's frame
                # v1 - v2 <= dx: a distance changes by at most a spacing per cell (Lipschitz 1);
                # without it the Jacobi iteration of this stencil has an unstable mode (an
                # oscillation along an axis grows by 5/3 per update), seen on a 40^3 cup grid.
                second = jnp.isfinite(v1) & jnp.isfinite(v2) & (v2 <= v1) & (v1 - v2 <= dx[axis])
                t = jnp.where(second, (4.0 * v1 - v2) / 3.0, v1)
                c = jnp.where(second, SECOND_ORDER_COEF * h2, h2)
            else:
                t, c = v1, jnp.full_like(value, h2)
            take = v1 < best_v1  # the nearer neighbour along the axis (ties: the lower index, as skfmm)
            best_v1 = jnp.where(take, v1, best_v1)
            best_t = jnp.where(take, t, best_t)
            best_c = jnp.where(take, c, best_c)
        t_axes.append(best_t)
        c_axes.append(best_c)
    u = _godunov(t_axes, c_axes)
    return jnp.where(frozen | blocked, value, u)


def _change(new, old):
    both = jnp.isfinite(new) & jnp.isfinite(old)
    diff = jnp.where(both, jnp.abs(new - old), jnp.where(jnp.isfinite(new) != jnp.isfinite(old), jnp.inf, 0.0))
    return jnp.max(diff)


def _iterate(value, side, frozen, blocked, dx, order, tol, max_iter, unroll, monotone):
    def body(state):
        v, _, it = state
        for _ in range(unroll - 1):
            u = _update(v, side, frozen, blocked, dx, order)
            v = jnp.minimum(v, u) if monotone else u
        u = _update(v, side, frozen, blocked, dx, order)
        u = jnp.minimum(v, u) if monotone else u
        return u, _change(u, v), it + unroll

    def cond(state):
        _, change, it = state
        return (change > tol) & (it < max_iter)

    init = (value, jnp.asarray(jnp.inf, value.dtype), jnp.asarray(0, jnp.int32))
    return jax.lax.while_loop(cond, body, init)


@functools.partial(jax.jit, static_argnames=("order", "unroll"))
def _solve(phi, blocked, dx, tol, max_iter, *, order, unroll):
    """dx (ndim,), tol and max_iter are traced: one compile per shape, dtype, order, unroll."""
    dx = [dx[i] for i in range(phi.ndim)]
    value, frozen = _initial(phi, blocked, dx)
    value = jnp.where(blocked, jnp.inf, value)
    side = phi >= 0
    tol_abs = tol * jnp.min(jnp.stack(dx))
    # Both orders: from +inf, each value the minimum of its old one and the update (monotone).
    value, change, iterations = _iterate(value, side, frozen, blocked, dx, order, tol_abs, max_iter, unroll, True)
    reached = jnp.isfinite(value) & ~blocked
    signed = jnp.where(reached, jnp.where(side, value, -value), jnp.inf)
    return signed, reached, {"iterations": iterations, "change": change}


def eikonal_distance(
    phi,
    blocked=None,
    dx: float | Sequence[float] = 1.0,
    *,
    order: int = 2,
    tol: float | None = None,
    max_iter: int | None = None,
    unroll: int = 4,
    dtype=None,
):
    """The signed distance to the zero level set of ``phi`` (N-D), a jitted JAX solve.

    phi: (n1, ..., nk) array; blocked: bool array of the same shape (True: masked, as in a
    masked ``phi`` for scikit-fmm) or None; dx: the spacing, one float or one per axis;
    order: 1 or 2 (the stencils of scikit-fmm's ``order``); tol: stop when an update changes
    no value by more than ``tol`` x min(dx) (default 1e-6 in float64, 1e-4 in float32: the
    first-order part stops at its exact fixed point anyway, the second-order part at tol);
    max_iter: updates per phase (default: the number of cells, beyond any path length);
    unroll: updates per loop test; dtype: of the solve (default: phi's floating dtype, or
    jax's default float).

    Returns (d, reached, info): d (same shape, jax array) signed like phi where ``reached``,
    +inf elsewhere (blocked or not connected to the interface); info: {"iterations" (updates
    done), "change" (the last update's largest change), "converged" (change <= tol x
    min(dx)), "dtype", "order"} (host values).
    Raises ValueError when phi has no zero level set among the unblocked cells.
    """
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order}")
    if dtype is None:
        dtype = phi.dtype if hasattr(phi, "dtype") and jnp.issubdtype(phi.dtype, jnp.floating) else None
        dtype = jnp.result_type(float) if dtype is None else dtype
    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:  # pyright: ignore[reportAttributeAccessIssue]  (jax.config exposes its flags as attributes)
        dtype = jnp.float32  # jax would truncate silently; say which ran through info["dtype"]
    phi = jnp.asarray(phi, dtype)
    if phi.ndim < 1:
        raise ValueError("phi must have at least one axis")
    blocked = jnp.zeros(phi.shape, bool) if blocked is None else jnp.asarray(blocked, bool)
    if blocked.shape != phi.shape:
        raise ValueError(f"blocked has shape {blocked.shape}, phi {phi.shape}")
    dx_t = tuple(float(v) for v in np.broadcast_to(np.asarray(dx, np.float64), (phi.ndim,)))
    if not all(math.isfinite(v) and v > 0 for v in dx_t):
        raise ValueError(f"dx must be finite and > 0 on every axis, got {dx}")
    if tol is None:
        tol = 1e-6 if np.dtype(dtype) == np.float64 else 1e-4
    max_iter = int(np.prod(phi.shape)) if max_iter is None else int(max_iter)
    d, reached, info = _solve(
        phi,
        blocked,
        jnp.asarray(dx_t, dtype),
        jnp.asarray(tol, dtype),
        jnp.asarray(max_iter, jnp.int32),
        order=order,
        unroll=unroll,
    )
    info = {k: v.item() for k, v in info.items()}
    if not bool(jnp.any(reached)):
        raise ValueError("phi has no zero level set among the unblocked cells: nothing to measure a distance from")
    info["converged"] = bool(info["change"] <= tol * min(dx_t))
    info["dtype"] = str(np.dtype(dtype))
    info["order"] = order
    return d, reached, info


def masked_distance(phi, dx: float | Sequence[float] = 1.0, *, order: int = 2, **kwargs):
    """``skfmm.distance``'s interface: ``phi`` a NumPy (masked) array, returns a float64
    ``np.ma.MaskedArray`` masked where ``phi`` is masked or unreachable, and the solver's info."""
    blocked = np.ma.getmaskarray(phi)
    data = np.ma.getdata(phi)
    d, reached, info = eikonal_distance(data, blocked, dx, order=order, **kwargs)
    reached = np.asarray(reached)
    out = np.ma.MaskedArray(np.where(reached, np.asarray(d, np.float64), 0.0), mask=~reached)
    return out, info


__all__ = ["eikonal_distance", "masked_distance"]
