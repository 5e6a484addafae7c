"""The far field: exact distances to the full cloud on a grid, blended with the SIREN near the surface.

Why (issue 14, measured): a SIREN taught only near the points (the paper) or with a share of
uniform queries (the quick preset) still fills free space with near-zero valleys — phantom
surfaces 0.1–0.2 (normalised) from any point, where a policy stalls — and, fitted to a
subsample, reads too much near thin structure it never saw. Neither more steps nor more
points nor more far queries removed them. Away from the surface the true distance is known
exactly at fit time (a KD-tree over every point), so the field stores it on a grid and lets
the network answer only where it is good: near the points.

With g(x) the trilinear interpolation of the grid distances and s(x) the SIREN,

    w   = smoothstep((g − r_in) / (r_out − r_in))      (0 near the surface, 1 far from it)
    s'  = clip(s, ℓ, g)                                 (``grid_guard``)
    f   = (1 − w) · s' + w · g

Trilinear interpolation of a 1-Lipschitz function d is a convex combination of corner values
each within |c − x| of d(x), so |g − d| <= Σ w_c |c − x| <= h·√3/2 = δ for a cell of side h
(the bound is reached at a cell's centre next to a kink). The lower clip ℓ is a lower bound of
d (``grid_guard_lower``):

* ``"interpolated"`` (the default): ℓ = g − δ;
* ``"corners"``: ℓ = min(max(g − δ, max_c (d_c − |c − x|)), g), the best of the eight cones the
  corners' exact distances d_c put under the 1-Lipschitz d (d(x) >= d_c − |c − x| for every
  corner c). It is exact at the nodes and, next to a plane, off only by the corners'
  misalignment with its normal, where g − δ is always δ under. Measured on the twelve
  sensor-like scans (EXPERIMENTS.md 5.7, the same fits read both ways): it halves the false
  obstacles the network's under-reads inside the guard make (office 10 views 0.30 → 0.16 %
  against the seen surface) but raises the missed ones where the cleaning left holes, which
  the SIREN's smooth under-read had filled (cabinet one view 0.16 → 0.29 %). With quick's
  cleaning of 5.7 both targets were met in 9 of 12 scans with g − δ and in 8 with the corners.
  With the cleaning of 5.8 the corners meet them on all six ten-view scans (office's false
  obstacles 0.115 → 0.069 %) and still raise the single views' missed rates, so ``quick``
  uses ``"by_views"``: the corners on an organised scan of several views, g − δ otherwise
  (``UDFConfig.resolved_for``, which ``fit_udf`` applies).

Hence, whatever the network does,
the guarded field reads d − 2δ <= f <= d + δ against the distance d to the full cloud
(G = 128 over [−1.1, 1.1]: δ = 0.015, so no over-read reaches the 0.02 margin of a missed
obstacle), and g (within δ) beyond r_out. Near the surface g >= d (interpolating across
the surface's kink over-reads), so the upper clip binds only where the network over-reads. Outside the grid's box the value continues as
g(clamp(x)) + |x − clamp(x)| (1-Lipschitz, an upper bound of the truth).

The grid is data computed from the cloud, not a learned parameter: gradients with respect
to it are stopped (a rollout's gradient w.r.t. the UDF reaches the SIREN weights only).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

from vger_jax.numerics import safe_norm


def grid_axis(resolution: int, half_width: float) -> np.ndarray:
    """The (G,) float64 node coordinates along each axis, from −half_width to +half_width."""
    return np.linspace(-half_width, half_width, resolution)


def grid_spacing(resolution: int, half_width: float) -> float:
    return 2.0 * half_width / (resolution - 1)


def grid_error_bound(resolution: int, half_width: float) -> float:
    """δ = h·√3/2: the largest |g − d| of trilinear interpolation of a 1-Lipschitz d."""
    return grid_spacing(resolution, half_width) * math.sqrt(3.0) / 2.0


def distance_grid(
    points_n: np.ndarray, resolution: int, half_width: float, *, exact_radius: float = 0.12, workers: int = -1
) -> np.ndarray:
    """(G, G, G) float32 distances from each grid node to the nearest of ``points_n`` (N, 3),
    normalised frame. Index [i, j, k] is node (x_i, y_j, z_k) of ``grid_axis``.

    Exact (scipy cKDTree, float64) at every node within ``exact_radius`` of the points. A
    KD-tree query far from a dense surface cloud is slow (measured: 0.25 ms a node against
    304 000 points, minutes for a 128³ grid), so farther nodes take an upper bound instead:
    the nearest point of the nearest *seed* node (a node within h of the cloud, found by a
    Euclidean distance transform). It over-reads by at most h·(1 + √3/2) (the nearest seed of
    the true nearest point is within h·√3/2 of it) and never under-reads; measured on the
    cabinet's fused cloud at G = 128: max 0.014, mean 0.0006.
    """
    from scipy import ndimage

    pts = np.asarray(points_n, np.float64).reshape(-1, 3)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValueError(f"distance_grid: need N >= 1 finite points, got shape {pts.shape}")
    g = int(resolution)
    ax = grid_axis(g, half_width)
    h = grid_spacing(g, half_width)
    tree = cKDTree(pts, leafsize=256)  # big leaves: faster far queries on dense surface clouds
    nodes = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    d_seed, i_seed = tree.query(nodes, k=1, distance_upper_bound=h, workers=workers)
    seed = np.isfinite(d_seed)
    nearest_seed = ndimage.distance_transform_edt(~seed.reshape(g, g, g), return_distances=False, return_indices=True)
    flat = np.ravel_multi_index(tuple(nearest_seed.reshape(3, -1)), (g, g, g))  # pyright: ignore[reportAttributeAccessIssue,reportOptionalMemberAccess]  (return_distances=False: an index array)
    out = np.linalg.norm(nodes - pts[i_seed[flat]], axis=1)  # upper bound everywhere
    out[seed] = d_seed[seed]
    # Exact where it matters; the known upper bound keeps each query's search ball small.
    todo = ~seed & (out <= exact_radius + h * (1.0 + math.sqrt(3.0) / 2.0))
    lo = 0.0
    for hi in np.unique(
        np.minimum(np.array([2 * h, 3 * h, 4 * h, 0.06, 0.08, 0.1, np.inf]), out[todo].max(initial=0.0))
    ):
        sel = todo & (out > lo) & (out <= hi)
        if sel.any():
            out[sel] = tree.query(nodes[sel], k=1, distance_upper_bound=hi * (1 + 1e-9) + 1e-12, workers=workers)[0]
        lo = hi
    return out.astype(np.float32).reshape(g, g, g)


def _cell(grid: jax.Array, half_width: float, xn: jax.Array):
    """(corner, t, outside): ``corner(a, b, c)`` the grid value at the corner (a, b, c) in {0, 1}³
    of the cell holding clamp(xn), t (..., 3) the position in that cell in [0, 1], and
    outside (...) = |xn − clamp(xn)|."""
    g = grid.shape[0]
    xc = jnp.clip(xn, -half_width, half_width)
    u = (xc + half_width) * ((g - 1) / (2.0 * half_width))
    i0 = jnp.clip(jnp.floor(u), 0, g - 2).astype(jnp.int32)
    t = u - i0.astype(u.dtype)
    i, j, k = i0[..., 0], i0[..., 1], i0[..., 2]
    grid = grid.astype(xn.dtype)

    def corner(a, b, c):
        return grid[i + a, j + b, k + c]

    return corner, t, safe_norm(xn - xc)


def trilinear(grid: jax.Array, half_width: float, xn: jax.Array) -> jax.Array:
    """Trilinear interpolation of ``grid`` (G, G, G) at normalised points xn (..., 3), continued
    outside the box as g(clamp(x)) + |x − clamp(x)|. Returns (...)."""
    return _interpolated(*_cell(grid, half_width, xn))


def _interpolated(at, t: jax.Array, outside: jax.Array) -> jax.Array:
    """``trilinear`` from ``_cell``'s (corner, t, outside)."""
    tx, ty, tz = t[..., 0], t[..., 1], t[..., 2]
    c00 = at(0, 0, 0) * (1 - tx) + at(1, 0, 0) * tx
    c10 = at(0, 1, 0) * (1 - tx) + at(1, 1, 0) * tx
    c01 = at(0, 0, 1) * (1 - tx) + at(1, 0, 1) * tx
    c11 = at(0, 1, 1) * (1 - tx) + at(1, 1, 1) * tx
    c0 = c00 * (1 - ty) + c10 * ty
    c1 = c01 * (1 - ty) + c11 * ty
    inside = c0 * (1 - tz) + c1 * tz
    return inside + outside


def corner_lower_bound(grid: jax.Array, half_width: float, xn: jax.Array) -> jax.Array:
    """max over the 8 corners c of xn's cell of grid[c] − |c − xn| (normalised units), minus
    |xn − clamp(xn)| outside the box: a lower bound of the distance wherever the corners'
    values are exact distances (``distance_grid`` within its ``exact_radius``), since a
    distance is 1-Lipschitz. Returns (...)."""
    return _corner_cones(*_cell(grid, half_width, xn), grid_spacing(grid.shape[0], half_width))


def _corner_cones(at, t: jax.Array, outside: jax.Array, h: float) -> jax.Array:
    """``corner_lower_bound`` from ``_cell``'s (corner, t, outside) and the grid spacing h."""
    best = None
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                offset = (t - jnp.asarray([a, b, c], t.dtype)) * h
                cone = at(a, b, c) - safe_norm(offset)
                best = cone if best is None else jnp.maximum(best, cone)
    return best - outside  # pyright: ignore[reportOptionalOperand]  (8 corners: never None)


def smoothstep(t: jax.Array) -> jax.Array:
    """3t² − 2t³ on [0, 1], 0 below and 1 above (C¹)."""
    t = jnp.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


GUARD_LOWER = ("interpolated", "corners")


def blend_with_grid(
    f_network: jax.Array,
    xn: jax.Array,
    grid: jax.Array,
    *,
    half_width: float,
    inner: float,
    outer: float,
    guard: bool,
    guard_lower: str = "interpolated",
) -> jax.Array:
    """The blended field (...) at normalised points xn (..., 3), from the network's value
    f_network (...) there and the distance grid (see the module docstring; ``guard_lower`` of
    ``GUARD_LOWER``, the lower clip ℓ)."""
    if guard_lower not in GUARD_LOWER:
        raise ValueError(f"guard_lower must be one of {GUARD_LOWER}, got {guard_lower!r}")
    grid = jax.lax.stop_gradient(grid)
    cell = _cell(grid, half_width, xn)  # one gather of the cell's corners for both reads
    gval = _interpolated(*cell)
    if guard:
        lower = gval - grid_error_bound(grid.shape[0], half_width)
        if guard_lower == "corners":
            cones = _corner_cones(*cell, grid_spacing(grid.shape[0], half_width))
            lower = jnp.minimum(jnp.maximum(lower, cones), gval)
        f_network = jnp.clip(f_network, lower, gval)
    w = smoothstep((gval - inner) / (outer - inner))
    return (1.0 - w) * f_network + w * gval


def blend_for_config(f_network: jax.Array, xn: jax.Array, grid: jax.Array, config) -> jax.Array:
    """``blend_with_grid`` with a ``UDFConfig``'s blend and guard settings (the UDF's field)."""
    if config.grid_guard_lower == "by_views":
        raise ValueError(
            'grid_guard_lower="by_views" depends on the cloud: settle it with config.resolved_for(cloud) '
            "(fit_udf does) before evaluating the field"
        )
    return blend_with_grid(
        f_network,
        xn,
        grid,
        half_width=config.grid_half_width,
        inner=config.blend_inner,
        outer=config.blend_outer,
        guard=config.grid_guard,
        guard_lower=config.grid_guard_lower,
    )
