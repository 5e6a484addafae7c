"""Geodesic guidance: a base DS that goes around obstacles instead of into them.

The paper's base DS is a straight-line attractor; the metric then removes the velocity along
the surface normal, so a trajectory facing a concave obstacle (a cup, a U, the underside of a
table) stalls in front of it. ``GeodesicGuidance`` replaces the straight line by the
direction of steepest descent of the geodesic distance-to-goal D in free space:

1. ``guidance_grid(field, lower, upper)``: the field f sampled on a regular grid over the
   scene box (jitted, in fixed-size batches; one grid serves every goal).
2. ``geodesic_guidance(grid, goal)``: free cells are f > r_eff(x) (r relaxed near the goal,
   see below); D by fast marching (scikit-fmm, second order) from the goal over the free
   cells, in world units. Blocked cells get D extended from their nearest free cell plus the
   distance to it (``scipy.ndimage.distance_transform_edt``), so D is finite everywhere the
   map has an answer and its gradient points out of blocked cells towards the goal.
3. At a state x: D and grad D (node gradients by central differences) by trilinear
   interpolation (JAX), so the direction is continuous in x; velocity
   -grad D / sqrt(|grad D|^2 + delta^2) at the attractor's speed profile
   v_max tanh(K D / v_max), blended smoothly (C1 smoothstep) into the attractor within
   ``blend_radius`` of the goal and wherever the grid has no answer: outside the grid, on its
   border, and in cells that cannot reach the goal (weight = trilinear interpolation of the
   0/1 "answer" grid, so the switch is continuous).

The clearance r (the rule, ``guidance_clearance``): r = f_half(k, beta, eps) + margin, with
f_half the distance where the metric's weight w = f_blow / (1 + f_blow) equals 1/2
(log k - 4 log(f + eps) - beta f = 0; k = 20, beta = 100: f_half = 0.1161), plus the
field's measured near-surface over-read (``inflation``, see ``field_error_margin``).
Closer than f_half the metric removes more than half of the normal velocity, so a gap the
grid calls free but that is narrower than 2 f_half is one the metric closes (the prototype's
r = 0.05 lost 20 % of reach that way).

The metric over the guidance (``GuidanceConfig.metric_sides``, default "approach"): it
removes only the velocity towards a surface (``MetricPolicy.sides``). In the band closer than
r the map points out towards the nearest free cell; the paper's two-sided metric removes most
of that outward velocity there (w > 1/2 below f_half) and a start in the band stalls; approach
only lets it leave. "both" keeps the paper's metric under the guidance.

Goals near surfaces (``GuidanceConfig.relax_goal``): a goal whose clearance c = f(goal) is
below r is declared free: within rho = 2 (r - c) of the goal, r_eff(x) =
r_g + (r - r_g) s(|x - g| / rho) with r_g = c / 2 and s the C1 smoothstep (0 at the goal, 1
beyond rho). ``goal_relax_radius`` gives the same rho to ``MetricPolicy``, which scales the
metric's weight by s there. A goal with c <= ``min_goal_clearance`` (on or inside an
obstacle) is a ``GoalUnreachableError``.

Differentiation: the distance map D is a constant for a given field and goal (built on the
host, not traced). Gradients of a rollout w.r.t. the starts, k, beta, the attractor's gain
and max_speed, the field's parameters (through the metric) and the goal (through the
attractor blend, the speed profile and the metric's relaxation, with the map held fixed:
``with_goal_fixed_map``) are exact derivatives of that function.

Goals: ``with_goal(g)`` with a concrete g rebuilds the map on the host (same grid, same
shapes: the compiled rollout is reused); with a traced g it raises, because a map cannot be
built under a trace. A batch of goals under vmap: ``stack_guidance`` of one map per goal,
vmapped over the base (see ``guidance_batch``).

All lengths (r, margins, blend radius) are in the policy's frame (``PolicyConfig.frame``):
normalised units of a UDF by default; ``frame_scale`` world units per policy unit.
"""

from __future__ import annotations

import dataclasses
import time
import types
from collections.abc import Callable, Sequence
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.numerics import concrete as _concrete
from vger_jax.numerics import safe_norm
from vger_jax.policy.base import GoalAttractor, goal_attractor

GRID_BATCH = 32_768  # field evaluations per jitted call while sampling the grid
GRADIENT_FLOOR = 0.05  # delta in -grad D / sqrt(|grad D|^2 + delta^2): finite, ~unit speed


class GoalUnreachableError(ValueError):
    """The goal is inside or on an obstacle, enclosed, or no start can reach it."""


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """Geodesic guidance settings; lengths in the policy's frame (see the module docstring)."""

    resolution: int = 64  # grid samples along each axis
    clearance: float | None = None  # r; None: the rule f_half(k, beta, eps) + margin + inflation
    margin: float = 0.02  # added to f_half by the rule
    inflation: float = 0.0  # the field's measured near-surface over-read, added to r
    blend_radius: float | None = None  # attractor blend near the goal; None: 3 grid spacings
    relax_goal: bool = True  # declare a goal closer than r to a surface free (relax r and the metric)
    min_goal_clearance: float = 1e-3  # a goal with f <= this is on or in an obstacle: an error
    solver: Literal["auto", "fmm", "jax"] = "auto"  # the distance map's eikonal solver (see resolve_solver)
    # The metric over the guidance (``MetricPolicy.sides``): "approach" blocks only the
    # velocity towards a surface, so a start closer than r can follow the map out of the band;
    # "both": the paper's two-sided metric.
    metric_sides: Literal["approach", "both"] = "approach"

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ValueError(f"GuidanceConfig.solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if self.metric_sides not in ("approach", "both"):
            raise ValueError(f"GuidanceConfig.metric_sides must be 'approach' or 'both', got {self.metric_sides!r}")

    def to_dict(self) -> dict:
        """The fields, and ``solver_used``: what ``solver`` resolves to in this process (the
        solver that built, or would build, the maps here)."""
        return {**dataclasses.asdict(self), "solver_used": resolve_solver(self.solver)}


SOLVERS = ("auto", "fmm", "jax")


def resolve_solver(solver: str = "auto") -> str:
    """The solver a ``GuidanceConfig.solver`` names, "fmm" or "jax". "fmm": scikit-fmm's fast marching
    (second order, host CPU); "jax": ``vger_jax.policy.eikonal`` (the same initialisation and
    second-order stencil, a jitted parallel iteration on jax's device); "auto": fmm when
    scikit-fmm imports and jax's default backend is the CPU (there it is the faster), else jax
    (on a GPU, and where scikit-fmm is not installed)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if solver != "auto":
        return solver
    if jax.default_backend() != "cpu":
        return "jax"
    try:
        import skfmm  # noqa: F401
    except ImportError:
        return "jax"
    return "fmm"


# ------------------------------------------------------------------------------- helpers


def smoothstep(t: jax.Array) -> jax.Array:
    """3 t^2 - 2 t^3 on [0, 1], 0 below, 1 above: C1, derivative 0 at both ends."""
    t = jnp.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def half_weight_distance(k: float, beta: float, eps: float = 1e-8) -> float:
    """The distance f where the metric's weight w(f) = 1/2 (log f_blow = 0), by bisection
    (log f_blow decreases monotonically in f). k = 20, beta = 100, eps = 1e-8: 0.1161."""
    if not (k > 0 and beta > 0 and eps > 0):
        raise ValueError(f"k, beta, eps must be > 0, got {k}, {beta}, {eps}")
    logit = lambda f: np.log(k) - 4.0 * np.log(f + eps) - beta * f
    lo, hi = 0.0, 1.0
    while logit(hi) > 0:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if logit(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def guidance_clearance(k: float, beta: float, eps: float = 1e-8, config: GuidanceConfig | None = None) -> float:
    """r in the policy's frame: ``config.clearance`` if set, else f_half + margin + inflation."""
    config = config or GuidanceConfig()
    if config.clearance is not None:
        return float(config.clearance) + float(config.inflation)
    return half_weight_distance(k, beta, eps) + float(config.margin) + float(config.inflation)


def goal_relax_radius(goal_clearance: float, r: float) -> float:
    """rho = 2 (r - c) for a goal of clearance c < r, else 0 (no relaxation)."""
    return max(0.0, 2.0 * (r - goal_clearance))


# ------------------------------------------------------------------------------- the grid


def _sample(field, x):
    """The field's signed distance where it has one (inside a solid is then blocked, not a
    far-from-surface free cell), else its unsigned value."""
    return field.signed(x) if _has_signed(field) else field(x)


def _has_signed(field) -> bool:
    """``field.signed`` exists and works: a wrapper (``FramedField``) defines it whether or not
    the field it wraps has one."""
    if not hasattr(field, "signed"):
        return False
    inner = getattr(field, "field", None)
    return inner is None or not callable(inner) or _has_signed(inner)


_field_batch_jit = jax.jit(_sample)


def _field_batch(field, x):
    """``_sample`` jitted; a plain function (not a pytree) is closed over instead."""
    if isinstance(field, types.FunctionType):
        return jax.jit(field)(x)
    return _field_batch_jit(field, x)


def _far_value(field, x):
    """(value (B,), exact (B,) bool) for fields whose value far from the surface is a cheap
    distance grid: a UDF with a far-field grid (``vger_jax.udf.grid``: f = g exactly where the
    blend weight w = 1, i.e. g >= blend_outer), also seen through the normalising wrappers
    (``FramedField``: scale * inner((x - c) / scale); the scenes' ``NormalizedField``:
    inner(x * scale + c) / scale), mirrored operation by operation so that ``value`` equals the
    field's own where ``exact``. None for any other field (evaluate it everywhere)."""
    if all(hasattr(field, a) for a in ("field", "center", "scale")):
        if hasattr(field, "_xn"):  # FramedField
            inner = _far_value(field.field, field._xn(x))
            return None if inner is None else (jnp.asarray(field.scale, x.dtype) * inner[0], inner[1])
        if hasattr(field, "_world"):  # NormalizedField (scenes)
            inner = _far_value(field.field, field._world(x))
            return None if inner is None else (inner[0] / field.scale.astype(x.dtype), inner[1])
        return None
    grid, config = getattr(field, "grid", None), getattr(field, "config", None)
    if grid is None or config is None or not hasattr(config, "blend_outer") or not hasattr(field, "params"):
        return None
    from vger_jax.udf.grid import trilinear  # the UDF's own interpolation (lazy: policy does not need udf)

    xn = (x - field.center.astype(x.dtype)) / field.scale.astype(x.dtype)
    g = trilinear(jax.lax.stop_gradient(grid), config.grid_half_width, xn)
    t = (g - config.blend_inner) / (config.blend_outer - config.blend_inner)
    return field.scale.astype(x.dtype) * g, t >= 1.0


def has_far_value(field) -> bool:
    """Whether ``guidance_grid`` can skip the network far from the surface for ``field``."""
    return _far_value(field, jnp.zeros((1, 3), jnp.float32)) is not None


_far_batch_jit = jax.jit(_far_value)


@dataclasses.dataclass(frozen=True, eq=False)
class GuidanceGrid:
    """A field sampled on a regular grid (host side, float64), reusable across goals.

    values: (nx, ny, nz) world units, the field at origin + index * spacing;
    origin (3,), spacing (3,) world units; field: the field (evaluated at goals);
    frame_scale: world units per policy unit (r and the other lengths are multiplied by it);
    seconds: wall time of the sampling. Compared by identity (it is static in the pytree).
    """

    values: np.ndarray
    origin: np.ndarray
    spacing: np.ndarray
    field: Any
    frame_scale: float
    seconds: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)

    def points(self) -> np.ndarray:
        """(nx, ny, nz, 3) world coordinates of the samples."""
        axes = [self.origin[i] + self.spacing[i] * np.arange(n) for i, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1)


def guidance_grid(
    field: Any,
    lower,
    upper,
    *,
    resolution: int | Sequence[int] = 64,
    frame_scale: float = 1.0,
    dtype=jnp.float32,
    progress_fn: Callable[[int, int], None] | None = None,
    skip_far: bool = True,
) -> GuidanceGrid:
    """Samples ``field`` on a grid over the box [lower, upper] (3,) world units (its
    ``signed`` distance when it has one, so the inside of a solid counts as blocked).

    resolution: samples per axis (int or 3 ints, >= 4). Evaluation is one jitted program of
    ``GRID_BATCH`` points, called on padded batches (one compile per field structure).
    progress_fn(done, total), if given, is called after each batch of network evaluations.
    skip_far: for a UDF with a far-field distance grid (``vger_jax.udf.grid``; also through
    its normalising wrappers), nodes where the field is that grid alone (blend weight 1) take
    its value without evaluating the network (the same number; ``_far_value``).
    """
    lower = np.asarray(lower, np.float64).reshape(-1)
    upper = np.asarray(upper, np.float64).reshape(-1)
    if lower.shape != (3,) or upper.shape != (3,) or not np.all(np.isfinite(lower)) or not np.all(np.isfinite(upper)):
        raise ValueError(f"lower and upper must be finite (3,) arrays, got {lower} and {upper}")
    if not np.all(upper > lower):
        raise ValueError(f"upper must exceed lower on every axis, got lower={lower.tolist()}, upper={upper.tolist()}")
    shape = tuple(int(n) for n in np.broadcast_to(np.asarray(resolution), (3,)))
    if min(shape) < 4:
        raise ValueError(f"resolution must be >= 4 samples per axis, got {resolution}")
    if not (np.isfinite(frame_scale) and frame_scale > 0):
        raise ValueError(f"frame_scale must be finite and > 0, got {frame_scale}")
    t0 = time.perf_counter()
    spacing = (upper - lower) / (np.asarray(shape) - 1)
    axes = [lower[i] + spacing[i] * np.arange(n) for i, n in enumerate(shape)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    total = len(points)
    batch = min(GRID_BATCH, total)
    out = np.empty(total, np.float64)
    pad = np.zeros((batch, 3), np.dtype(dtype))
    todo = np.arange(total)
    far = skip_far and not _has_signed(field) and not isinstance(field, types.FunctionType)
    if far and has_far_value(field):
        # Far from the surface the field is its distance grid: evaluate that (cheap) on every
        # node, and the network only where the blend still uses it.
        exact = np.empty(total, bool)
        for i in range(0, total, batch):
            chunk = points[i : i + batch]
            pad[: len(chunk)] = chunk
            value, ok = _far_batch_jit(field, jnp.asarray(pad))
            out[i : i + len(chunk)] = np.asarray(value)[: len(chunk)]
            exact[i : i + len(chunk)] = np.asarray(ok)[: len(chunk)]
        todo = np.flatnonzero(~exact)
    for i in range(0, len(todo), batch):
        idx = todo[i : i + batch]
        pad[: len(idx)] = points[idx]
        out[idx] = np.asarray(_field_batch(field, jnp.asarray(pad)))[: len(idx)]
        if progress_fn is not None:
            progress_fn(min(i + batch, len(todo)), len(todo))
    values = out.reshape(shape)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"the field is not finite at {int((~np.isfinite(values)).sum())} of {total} grid samples")
    return GuidanceGrid(values, lower, spacing, field, float(frame_scale), time.perf_counter() - t0)


# ------------------------------------------------------------------------------- the map


@dataclasses.dataclass(frozen=True, eq=False)
class _Source:
    """What a map was built from (static in the pytree; compared by identity)."""

    grid: GuidanceGrid
    config: GuidanceConfig
    r: float  # policy units
    attractor: GoalAttractor


def _marching_distance(phi: np.ma.MaskedArray, dx: np.ndarray, solver: str) -> tuple[np.ma.MaskedArray, dict]:
    """skfmm.distance(phi, dx) (second order) by the resolved ``solver``: the signed distance,
    masked where phi is masked or unreachable, and {"solver": "fmm" | "jax", ...its info}."""
    used = resolve_solver(solver)
    if used == "fmm":
        try:
            import skfmm  # host-only dependency, imported where it is used
        except ImportError as err:
            raise ImportError(
                "GuidanceConfig(solver='fmm') needs scikit-fmm (pip install scikit-fmm); solver='jax' or 'auto' do not"
            ) from err
        d = skfmm.distance(phi, dx=tuple(float(q) for q in dx))  # pyright: ignore[reportArgumentType]  (scikit-fmm takes one spacing per axis)
        return d, {"solver": "fmm"}
    from vger_jax.policy.eikonal import masked_distance

    d, info = masked_distance(phi, tuple(float(q) for q in dx), order=2)
    if not info["converged"]:
        import logging

        logging.getLogger("vger_jax").warning(
            "the jax eikonal solve stopped after %d updates (change %.3g)", info["iterations"], info["change"]
        )
    return d, {"solver": "jax", **info}


def _distance_map(grid: GuidanceGrid, goal: np.ndarray, r: float, config: GuidanceConfig):
    """(D filled (n,), answer (n,), rho, goal clearance, stats) in world units."""
    from scipy import ndimage

    s = grid.frame_scale
    goal_clearance = float(np.asarray(_field_batch(grid.field, jnp.asarray(goal[None], jnp.float32)))[0]) / s
    if not np.isfinite(goal_clearance) or goal_clearance <= config.min_goal_clearance:
        raise GoalUnreachableError(
            f"goal {goal.tolist()} is on or inside an obstacle (field {goal_clearance:.4g} policy units "
            f"<= min_goal_clearance {config.min_goal_clearance:g}); no trajectory can reach it"
        )
    # Lengths in units of the largest spacing h, from integer indices: the marching then sees
    # bitwise the same input for a scene and a scaled, shifted copy of it (scikit-fmm and the
    # EDT's tie-breaking amplify 1e-16 differences into ~0.1 of D in places).
    h = float(grid.spacing.max())
    ratio = np.round(grid.spacing / h, 12)
    goal_index = np.round((goal - grid.origin) / grid.spacing, 9)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), -1)
    dist_units = np.linalg.norm((index - goal_index) * ratio, axis=-1)
    dist_goal = h * dist_units
    r_eff = np.full(grid.shape, r * s)
    rho = 0.0
    if config.relax_goal and goal_clearance < r:
        rho = goal_relax_radius(goal_clearance, r)
        r_g = 0.5 * goal_clearance
        t = np.clip(dist_goal / (rho * s), 0.0, 1.0)
        r_eff = s * (r_g + (r - r_g) * t * t * (3 - 2 * t))
    free = grid.values > r_eff
    lo, hi = grid.origin, grid.origin + grid.spacing * (np.asarray(grid.shape) - 1)
    if np.any(goal < lo) or np.any(goal > hi):
        raise GoalUnreachableError(f"goal {goal.tolist()} is outside the guidance grid [{lo.tolist()}, {hi.tolist()}]")
    # The zero level set: a ball of one largest spacing around the goal (holds >= 1 node).
    r0 = h
    seed = (dist_units <= 1.0) & free
    if not seed.any():
        raise GoalUnreachableError(
            f"goal {goal.tolist()} has no free grid node within {r0:.4g} (clearance {goal_clearance:.4g} policy "
            f"units, r = {r:.4g}{'' if config.relax_goal else ', relax_goal off'}); refine the grid or move the goal"
        )
    phi = np.ma.MaskedArray(dist_units - 1.0, mask=~free)
    d, solve_info = _marching_distance(phi, ratio, config.solver)
    reach_mask = ~np.ma.getmaskarray(d) & free
    D = np.where(reach_mask, h * (np.ma.getdata(d) + 1.0), np.nan)
    D = np.where(seed, np.minimum(np.nan_to_num(D, nan=np.inf), dist_goal), D)  # exact inside the seed ball
    if reach_mask.sum() <= seed.sum():
        raise GoalUnreachableError(
            f"goal {goal.tolist()} is enclosed: only {int(reach_mask.sum())} free grid cells connect to it"
        )
    # Blocked and unreachable cells: D of the nearest reachable cell + the distance to it.
    edt, idx = ndimage.distance_transform_edt(~reach_mask, sampling=ratio, return_indices=True)  # pyright: ignore[reportGeneralTypeIssues]  (return_indices=True: (distances, indices))
    nearest = D[tuple(idx)]
    filled = np.where(reach_mask, D, nearest + h * edt)
    # An answer where reachable, or blocked with a reachable nearest free cell; nothing in
    # free cells that cannot reach the goal (they may be far from it through a wall).
    _, idx_free = ndimage.distance_transform_edt(~free, sampling=ratio, return_indices=True)  # pyright: ignore[reportGeneralTypeIssues]  (return_indices=True: (distances, indices))
    blocked_ok = ~free & reach_mask[tuple(idx_free)]
    answer = (reach_mask | blocked_ok).astype(np.float64)
    answer[0, :, :] = answer[-1, :, :] = answer[:, 0, :] = answer[:, -1, :] = answer[:, :, 0] = answer[:, :, -1] = 0.0
    stats = {
        "free_fraction": float(free.mean()),
        "reachable_fraction": float(reach_mask.mean()),
        "goal_clearance": goal_clearance,
        "relax_radius": rho,
        "solve": solve_info,
    }
    return filled, answer, rho, goal_clearance, stats


@struct.dataclass
class GeodesicGuidance:
    """x' = mix(-grad D direction at the attractor's speed profile, attractor), see module.

    attractor: the ``GoalAttractor`` (holds the goal, gain, max_speed in world units);
    distance (nx, ny, nz): D, world units (constant w.r.t. differentiation);
    gradient (nx, ny, nz, 3): grad D at the nodes (second-order central differences),
    dimensionless; interpolated trilinearly, so the direction is continuous in x and varies
    linearly across a ridge of D (two equal ways round) instead of being flat over a cell;
    answer (nx, ny, nz): 1 where the map has an answer, 0 else (trilinear -> blend weight);
    origin (3,), spacing (3,): world units; map_goal (3,): the goal the map was built for;
    blend_radius (): world units; relax_radius (): world units (0: no relaxation);
    clearance (): r in world units (informational); source: what it was built from (static).
    """

    attractor: GoalAttractor
    distance: jax.Array
    gradient: jax.Array
    answer: jax.Array
    origin: jax.Array
    spacing: jax.Array
    map_goal: jax.Array
    blend_radius: jax.Array
    relax_radius: jax.Array
    clearance: jax.Array
    source: _Source = struct.field(pytree_node=False, default=None)

    @property
    def goal(self) -> jax.Array:
        return self.attractor.goal

    def with_goal(self, goal) -> GeodesicGuidance:
        """The guidance towards ``goal``: the same object when it equals the map's goal, else
        a map rebuilt on the host on the same grid. A traced goal raises (no map can be built
        under a trace): use ``with_goal_fixed_map`` to differentiate w.r.t. the goal with the
        map held, or ``guidance_batch`` for a batch of goals."""
        concrete = _concrete(goal)
        if concrete is None:
            raise TypeError(
                "GeodesicGuidance.with_goal got a traced goal: the distance map is built on the host. "
                "Use guidance_batch(...) for a batch of goals under vmap, or with_goal_fixed_map(goal) "
                "to differentiate w.r.t. the goal with the map held constant"
            )
        map_goal = _concrete(self.map_goal)
        goal = np.asarray(concrete, np.float64)
        if map_goal is not None and np.array_equal(goal, np.asarray(map_goal, np.float64)):
            return self.with_goal_fixed_map(jnp.asarray(concrete, self.attractor.goal.dtype))
        if self.source is None:
            raise ValueError(
                "this GeodesicGuidance has no grid to rebuild its map from; build it with geodesic_guidance"
            )
        src = self.source
        return _build(src.grid, goal, src.r, src.config, src.attractor, dtype=self.distance.dtype, source=src)

    def with_goal_fixed_map(self, goal) -> GeodesicGuidance:
        """The attractor re-aimed at ``goal`` (traced or not), the map kept: for gradients
        w.r.t. the goal at the goal the map was built for (where the map is constant)."""
        return self.replace(attractor=self.attractor.with_goal(jnp.asarray(goal)))  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    # --- evaluation ---
    def _interp(self, grid: jax.Array, x: jax.Array) -> jax.Array:
        """Trilinear interpolation of ``grid`` (nx, ny, nz, ...) at one point x (3,), clamped."""
        n = jnp.asarray(grid.shape[:3])
        u = (x - self.origin.astype(x.dtype)) / self.spacing.astype(x.dtype)
        u = jnp.clip(u, 0.0, (n - 1).astype(x.dtype))
        i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
        t = u - i0.astype(x.dtype)
        g = grid.astype(x.dtype)
        c = jax.lax.dynamic_slice(g, (i0[0], i0[1], i0[2]) + (0,) * (g.ndim - 3), (2, 2, 2) + g.shape[3:])
        t = t.reshape((3,) + (1,) * (g.ndim - 3))
        c = c[0] * (1 - t[0]) + c[1] * t[0]
        c = c[0] * (1 - t[1]) + c[1] * t[1]
        return c[0] * (1 - t[2]) + c[1] * t[2]

    def _one(self, x: jax.Array) -> jax.Array:
        D = self._interp(self.distance, x)
        dD = self._interp(self.gradient, x)
        answer = self._interp(self.answer, x)
        n = jnp.asarray(self.distance.shape) - 1
        u = (x - self.origin.astype(x.dtype)) / self.spacing.astype(x.dtype)
        inside = jnp.all((u >= 0) & (u <= n.astype(x.dtype)))
        speed = self.attractor.speed_at_distance(jnp.maximum(D, 0.0))
        scale = jnp.sqrt(jnp.sum(dD * dD) + GRADIENT_FLOOR**2)
        v_geo = -dD * (speed / scale)
        near = 1.0 - smoothstep(safe_norm(x - self.goal) / self.blend_radius.astype(x.dtype))
        weight = jnp.where(inside, answer, 0.0) * (1.0 - near)
        return weight * v_geo + (1.0 - weight) * self.attractor(x)

    def geodesic_distance(self, x: jax.Array) -> jax.Array:
        """D (...) at x (..., 3) by trilinear interpolation (clamped outside the grid)."""
        flat = jnp.asarray(x).reshape(-1, 3)
        return jax.vmap(lambda p: self._interp(self.distance, p))(flat).reshape(x.shape[:-1])

    def has_answer(self, x: jax.Array) -> jax.Array:
        """(...) weight in [0, 1]: how much of the velocity at x comes from the map."""
        flat = jnp.asarray(x).reshape(-1, 3)
        return jax.vmap(lambda p: self._interp(self.answer, p))(flat).reshape(x.shape[:-1])

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        if x.ndim == 1:
            return self._one(x)
        return jax.vmap(self._one)(x.reshape(-1, 3)).reshape(x.shape)

    def unreachable_starts(self, starts) -> np.ndarray:
        """Indices of starts (B, 3) (host, concrete) where the map has no answer (< 1/2)."""
        starts = np.atleast_2d(np.asarray(starts, np.float64))
        answer = np.asarray(self.has_answer(jnp.asarray(starts, self.distance.dtype)))
        return np.flatnonzero(answer < 0.5)


def _build(
    grid: GuidanceGrid,
    goal: np.ndarray,
    r: float,
    config: GuidanceConfig,
    attractor: GoalAttractor,
    dtype=jnp.float32,
    source: _Source | None = None,
) -> GeodesicGuidance:
    filled, answer, rho, _, _ = _distance_map(grid, goal, r, config)
    s = grid.frame_scale
    blend = (config.blend_radius * s) if config.blend_radius is not None else 3.0 * float(grid.spacing.max())
    att = attractor.with_goal(jnp.asarray(goal, attractor.goal.dtype))
    return GeodesicGuidance(
        attractor=att,
        distance=jnp.asarray(filled, dtype),
        gradient=jnp.asarray(np.stack(np.gradient(filled, *grid.spacing, edge_order=2), -1), dtype),  # pyright: ignore[reportCallIssue,reportArgumentType]  (np.gradient of a 3-D array: a list)
        answer=jnp.asarray(answer, dtype),
        origin=jnp.asarray(grid.origin, dtype),
        spacing=jnp.asarray(grid.spacing, dtype),
        map_goal=jnp.asarray(goal, att.goal.dtype),
        blend_radius=jnp.asarray(blend, dtype),
        relax_radius=jnp.asarray(rho * s, dtype),
        clearance=jnp.asarray(r * s, dtype),
        # The same source object for every goal of a grid: the pytree's static part is then
        # equal, and a rollout compiled for one goal serves the next.
        source=source if source is not None else _Source(grid, config, r, attractor),
    )


def geodesic_guidance(
    grid: GuidanceGrid,
    goal,
    *,
    r: float | None = None,
    config: GuidanceConfig | None = None,
    k: float = 20.0,
    beta: float = 100.0,
    eps: float = 1e-8,
    gain: float = 1.0,
    max_speed: float = 1.0,
    dtype=jnp.float32,
) -> GeodesicGuidance:
    """The guidance towards ``goal`` (3,) world units over ``grid``.

    r: the clearance in policy units (default: ``guidance_clearance(k, beta, eps, config)``);
    gain (1/time) and max_speed (policy units/time) of the attractor's speed profile (the
    world attractor gets max_speed * frame_scale). Raises ``GoalUnreachableError`` for a goal
    on/inside an obstacle, outside the grid, or enclosed.
    """
    config = config or GuidanceConfig()
    goal = np.asarray(goal, np.float64).reshape(-1)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be a finite (3,) array, got {goal}")
    r = guidance_clearance(k, beta, eps, config) if r is None else float(r)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"r must be finite and > 0, got {r}")
    attractor = goal_attractor(jnp.asarray(goal, dtype), gain, max_speed * grid.frame_scale)
    return _build(grid, goal, r, config, attractor, dtype=dtype)


def stack_guidance(guidances: Sequence[GeodesicGuidance]) -> GeodesicGuidance:
    """One pytree with a leading goal axis from maps built on the same grid (for vmap)."""
    if not guidances:
        raise ValueError("stack_guidance needs at least one guidance")
    first = guidances[0]
    for g in guidances[1:]:
        if g.source is not first.source and (
            g.source is None or first.source is None or g.source.grid is not first.source.grid
        ):
            raise ValueError("stack_guidance: every guidance must come from the same GuidanceGrid")
    stripped = [g.replace(source=first.source) for g in guidances]  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *stripped)


def guidance_batch(guidance: GeodesicGuidance, goals) -> GeodesicGuidance:
    """One map per goal (G, 3), stacked: ``jax.vmap(lambda b: rollout(policy.replace(base=b),
    starts, ...))(guidance_batch(policy.base, goals))`` rolls out every goal at once."""
    goals = np.asarray(goals, np.float64)
    if goals.ndim != 2 or goals.shape[1] != 3:
        raise ValueError(f"goals must have shape (G, 3), got {goals.shape}")
    return stack_guidance([guidance.with_goal(g) for g in goals])


def require_reachable(guidance: GeodesicGuidance, starts) -> np.ndarray:
    """Raises ``GoalUnreachableError`` when no start of (B, 3) can reach the goal; returns the
    indices of the starts that cannot (empty when all can)."""
    starts = np.atleast_2d(np.asarray(starts, np.float64))
    bad = guidance.unreachable_starts(starts)
    if len(bad) == len(starts):
        raise GoalUnreachableError(
            f"no start can reach goal {np.asarray(guidance.goal).tolist()}: all {len(starts)} start(s) lie where "
            "the free space does not connect to it (the goal is enclosed, or the starts are)"
        )
    return bad


__all__ = [
    "GeodesicGuidance",
    "GoalUnreachableError",
    "GuidanceConfig",
    "GuidanceGrid",
    "field_error_margin",
    "geodesic_guidance",
    "goal_relax_radius",
    "guidance_batch",
    "guidance_clearance",
    "guidance_grid",
    "half_weight_distance",
    "make_guided_policy",
    "require_reachable",
    "smoothstep",
    "stack_guidance",
]


def make_guided_policy(
    field: Any,
    goal,
    *,
    lower=None,
    upper=None,
    grid: GuidanceGrid | None = None,
    config=None,
    guidance: GuidanceConfig | None = None,
    starts=None,
    dtype=jnp.float32,
):
    """The metric policy over ``field`` with ``GeodesicGuidance`` as its base DS.

    grid: a ``GuidanceGrid`` of this field (reuse one across goals), or lower/upper (3,) world
    units to sample one with ``guidance.resolution`` samples per axis. config: the
    ``PolicyConfig`` (k, beta, eps, gain, max_speed, frame); guidance: the
    ``GuidanceConfig``. starts (B, 3), if given, are checked: ``GoalUnreachableError`` when
    none can reach the goal. The policy's metric is relaxed near the goal by the same radius
    as the map (``MetricPolicy.relax_radius``) and acts on the sides ``guidance.metric_sides``
    names (approach only by default; "both" is the paper's metric). Returns a ``MetricPolicy``.
    """
    from vger_jax.policy.metric import PolicyConfig, field_frame_scale, make_policy

    config = config or PolicyConfig()
    guidance = guidance or GuidanceConfig()
    scale = field_frame_scale(field) if config.frame == "field" else None
    frame_scale = 1.0 if scale is None else float(np.asarray(scale))
    if grid is None:
        if lower is None or upper is None:
            raise ValueError("make_guided_policy needs a grid or the box (lower, upper) to sample one")
        grid = guidance_grid(field, lower, upper, resolution=guidance.resolution, frame_scale=frame_scale, dtype=dtype)
    elif not np.isclose(grid.frame_scale, frame_scale):
        raise ValueError(f"the grid's frame_scale {grid.frame_scale} differs from the policy's {frame_scale}")
    base = geodesic_guidance(
        grid,
        goal,
        config=guidance,
        k=config.k,
        beta=config.beta,
        eps=config.eps,
        gain=config.gain,
        max_speed=config.max_speed,
        dtype=dtype,
    )
    policy = make_policy(field, jnp.asarray(np.asarray(goal), dtype), config=config, base=base)
    # relax_radius 0: off (an array, so goals share one compile)
    policy = policy.replace(relax_radius=base.relax_radius, sides=guidance.metric_sides)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)
    if starts is not None:
        require_reachable(base, starts)
    return policy


def field_error_margin(
    field: Any,
    points,
    *,
    band: float,
    n_queries: int = 20_000,
    quantile: float = 0.95,
    seed: int = 0,
    dtype=jnp.float32,
) -> dict:
    """How much ``field`` over-reads the distance near the surface, against ``points`` (N, 3).

    Queries are cloud points displaced by |N(0, band/2)| along random directions, kept where
    the true distance (cKDTree to the finite points, float64) is below ``band`` (world
    units); over-read = f(q) - d(q). Returns {"margin": the ``quantile`` of max(over-read, 0)
    (world units; add it to the guidance's r, divided by the frame scale, as
    ``GuidanceConfig.inflation``), "over_read_max", "under_read_max", "n_queries"}.
    """
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        raise ValueError("field_error_margin needs at least 2 finite points")
    if not band > 0:
        raise ValueError(f"band must be > 0, got {band}")
    rng = np.random.default_rng(seed)
    base = pts[rng.integers(0, len(pts), n_queries)]
    direction = rng.normal(size=(n_queries, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    q = base + direction * np.abs(rng.normal(0.0, band / 2, (n_queries, 1)))
    d = cKDTree(pts).query(q, workers=-1)[0]
    keep = d < band
    q, d = q[keep], d[keep]
    f = np.empty(len(q))
    for i in range(0, len(q), GRID_BATCH):
        chunk = np.zeros((GRID_BATCH, 3), np.dtype(dtype))
        part = q[i : i + GRID_BATCH]
        chunk[: len(part)] = part
        values = (
            jax.jit(field)(jnp.asarray(chunk))
            if isinstance(field, types.FunctionType)
            else _field_unsigned(field, jnp.asarray(chunk))
        )
        f[i : i + len(part)] = np.asarray(values)[: len(part)]
    err = f - d
    return {
        "margin": float(np.quantile(np.maximum(err, 0.0), quantile)),
        "over_read_max": float(err.max()),
        "under_read_max": float(-err.min()),
        "n_queries": int(len(q)),
        "band": float(band),
        "quantile": quantile,
    }


_field_unsigned = jax.jit(lambda field, x: field(x))
