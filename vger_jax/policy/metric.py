"""Metric-modulated motion (paper §3.3): x' = G(x)^-1 g_base(x), G = I + f_blow u u^T.

With f the unsigned distance field, u = grad f / |grad f| and
f_blow = k / (f + eps)^4 * exp(-beta f), Sherman–Morrison gives

    x' = [I - w u u^T] g_base(x),   w = f_blow / (1 + f_blow),

which is also the minimiser of the local QP  1/2 v^T G v - v^T g_base  (``qp_velocity``).

Sides (``MetricPolicy.sides``): "both" (the paper's) removes the fraction w of the velocity
along +-u, towards the surface and away from it alike; a state close to a surface can then
leave it only tangentially. "approach" removes the fraction w of the approaching part only,
x' = g - w m(u.g) u with m(s) = (s - sqrt(s^2 + (delta |g|)^2)) / 2, a smooth min(s, 0)
(``SIDE_SOFTNESS`` delta = 0.1): the velocity towards the surface is blocked as before, the
velocity away from it passes (m -> 0 as s / |g| grows; at s = 0 it pushes out by
w delta |g| / 2). With w = 1 it is the smoothed projection of g onto {v : u.v >= 0}, the
constraint of a control-barrier QP, and the barrier RMPs of RMPflow and Geometric Fabrics act
on approach only in the same way. Geodesic guidance uses it (``GuidanceConfig.metric_sides``):
its base points out of the band closer than r, and the paper's two-sided metric stops a start
there from leaving (EXPERIMENTS section 7).

Numerics (PAPER_NOTES §5): f_blow itself overflows float32 near the surface, and a SIREN can
predict f < 0. The policy therefore never forms f_blow: w is computed as
sigmoid(log k - 4 log(max(f, 0) + eps) - beta max(f, 0)), which is finite for every finite f
(w -> 1 on and inside the surface); a zero gradient gives u = 0 (no modulation) instead of
0/0. ``metric_tensor`` forms G explicitly for inspection and the QP, with f_blow evaluated
from the same log-domain value and capped so that G and G v stay finite.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax import numerics
from vger_jax.numerics import safe_norm, safe_normalize
from vger_jax.policy.base import GoalAttractor, goal_attractor

FRAMES = ("field", "world")
SIDES = ("both", "approach")  # MetricPolicy.sides: the paper's two-sided metric, or approach only
SIDE_SOFTNESS = 0.1  # delta of the smooth min(s, 0) of sides="approach", a fraction of |g|


def field_frame_scale(field: Any):
    """World units per policy unit for ``field``: its ``scale`` when it stores a
    normalisation (it has ``center``, ``scale`` and ``normalized``, as a ``UDF`` and a
    ``FramedField`` do), else None (world units). May be a tracer (a UDF under ``jax.grad``)."""
    if all(hasattr(field, name) for name in ("center", "scale", "normalized")):
        return jnp.asarray(field.scale)
    return None


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The metric and the default base DS; paper values (§3.3) as defaults."""

    k: float = 20.0  # blow-up strength k (paper: 20)
    beta: float = 100.0  # exponential decay rate of the blow-up, 1 / world unit (paper: 100)
    eps: float = 1e-8  # keeps 1 / (f + eps)^4 finite on the surface, world units (paper: 1e-8)
    gain: float = 1.0  # goal attractor rate K near the goal, 1 / time
    max_speed: float = 1.0  # goal attractor speed bound, policy units / time
    # "field": k, beta, eps, max_speed (and a rollout's goal tolerance) are in the field's
    # normalised units when the field stores its normalisation (a UDF: x_n = (x - center) /
    # scale; see ``field_frame_scale``), the paper's setting; "world": in world units, as
    # before. Goals, starts and trajectories are world units either way.
    frame: str = "field"

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"PolicyConfig.frame must be one of {FRAMES}, got {self.frame!r}")


def distance_and_gradient(field: Any, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """f(x) (...) and grad f(x) (..., 3) for x (..., 3), from one reverse pass per point.

    One ``jax.value_and_grad`` per state (vmapped over the leading axes) evaluates the
    field once for both; for a SIREN the batch becomes matrix-matrix products.
    """
    value_and_grad = jax.value_and_grad(lambda p: field(p))
    if x.ndim == 1:
        return value_and_grad(x)
    flat = x.reshape(-1, 3)
    f, df = jax.vmap(value_and_grad)(flat)
    return f.reshape(x.shape[:-1]), df.reshape(x.shape)


def blow_up_logit(f: jax.Array, k: jax.Array, beta: jax.Array, eps: jax.Array) -> jax.Array:
    """log f_blow = log k - 4 log(max(f, 0) + eps) - beta max(f, 0); finite for finite f.

    Negative predicted distances are treated as on the surface (f = 0): the strongest
    blocking, and no exp(-beta f) growth inside the surface.
    """
    f_pos = jnp.maximum(f, 0.0)
    return jnp.log(k) - 4.0 * jnp.log(f_pos + eps) - beta * f_pos


def modulation_weight(f: jax.Array, k: jax.Array, beta: jax.Array, eps: jax.Array) -> jax.Array:
    """w = f_blow / (1 + f_blow) = sigmoid(log f_blow), in [0, 1]; never overflows."""
    return jax.nn.sigmoid(blow_up_logit(f, k, beta, eps))


def blow_up(f: jax.Array, k: jax.Array, beta: jax.Array, eps: jax.Array) -> jax.Array:
    """f_blow, capped at sqrt(largest float) so that G = I + f_blow u u^T and G v stay finite."""
    logit = blow_up_logit(f, k, beta, eps)
    cap = 0.5 * np.log(np.finfo(jnp.result_type(logit)).max)
    return jnp.exp(jnp.minimum(logit, cap))


def modulate(v: jax.Array, u: jax.Array, w: jax.Array, sides: str = "both") -> jax.Array:
    """[I - w u u^T] v for v, u (..., 3) and w (...): removes the fraction w of v along u.

    sides="approach": removes the fraction w of the approaching part only, v - w m(u.v) u with
    m the smooth min(s, 0) of the module docstring (finite gradients at v = 0)."""
    s = jnp.sum(u * v, -1)
    if sides == "both":
        return v - (w * s)[..., None] * u
    if sides != "approach":
        raise ValueError(f"sides must be one of {SIDES}, got {sides!r}")
    soft2 = SIDE_SOFTNESS**2 * jnp.sum(v * v, -1)
    tiny = jnp.asarray(np.finfo(jnp.result_type(s)).tiny, s.dtype)
    m = 0.5 * (s - jnp.sqrt(s * s + soft2 + tiny))
    return v - (w * m)[..., None] * u


@struct.dataclass
class MetricPolicy:
    """x' = [I - w(f) u u^T] base(x): the paper's collision-avoiding policy.

    field: distance-field pytree, field(x) (..., 3) -> (...), world units;
    base: base-DS pytree, base(x) (..., 3) -> (..., 3) world units / time, with ``.goal``
    and ``.with_goal``; k (), beta () 1 / world unit, eps () world units: arrays, so
    ``jax.grad`` reaches them (and the field's and base's parameters) unchanged.
    """

    field: Any
    base: Any
    k: jax.Array
    beta: jax.Array
    eps: jax.Array
    # World units per policy unit: the metric reads f / frame_scale (k, beta, eps in the
    # field's normalised units); 1 = world units.
    frame_scale: Any = 1.0
    # Goal relaxation radius rho, world units (None: off): the metric's weight is scaled by
    # smoothstep(|x - goal| / rho), so a goal near a surface can be approached (see
    # ``vger_jax.policy.guidance``).
    relax_radius: Any = None
    # "both": the paper's two-sided metric; "approach": only the velocity towards the surface
    # is removed (see the module docstring). Static: a change is a new compile.
    sides: str = struct.field(pytree_node=False, default="both")

    @property
    def goal(self) -> jax.Array:
        """(3,) world units."""
        return self.base.goal

    def with_goal(self, goal: jax.Array) -> MetricPolicy:
        """The same policy aimed at another goal (works with a traced goal under vmap for the
        attractor and the learned base; a ``GeodesicGuidance`` base rebuilds its map, and its
        goal relaxation radius comes along)."""
        base = self.base.with_goal(goal)
        if self.relax_radius is not None and hasattr(base, "relax_radius"):
            return self.replace(base=base, relax_radius=base.relax_radius)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)
        return self.replace(base=base)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    def velocity_and_distance(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(x' (..., 3), f(x) (...)) for x (..., 3); f comes free with the velocity."""
        f, df = distance_and_gradient(self.field, x)
        u, _ = safe_normalize(df)
        w = self.weight(x, f)
        return modulate(self.base(x), u, w, self.sides), f

    def weight(self, x: jax.Array, f: jax.Array) -> jax.Array:
        """The metric's weight w (...) at states x (..., 3) with field values f (...)."""
        scale = jnp.asarray(self.frame_scale, f.dtype)
        w = modulation_weight(f / scale, self.k, self.beta, self.eps)
        if self.relax_radius is not None:
            rho = jnp.asarray(self.relax_radius, f.dtype)
            t = safe_norm(x - self.goal.astype(x.dtype)) / jnp.where(rho > 0, rho, 1.0)
            t = jnp.clip(t, 0.0, 1.0)
            w = w * jnp.where(rho > 0, t * t * (3.0 - 2.0 * t), 1.0)
        return w

    def __call__(self, x: jax.Array) -> jax.Array:
        """x (..., 3) world units -> x' (..., 3) world units / time."""
        return self.velocity_and_distance(x)[0]


def make_policy(field: Any, goal, *, config: PolicyConfig | None = None, base: Any | None = None) -> MetricPolicy:
    """A ``MetricPolicy`` around ``field`` towards ``goal`` (3,).

    base: a base-DS pytree (e.g. a fitted ``LearnedBaseDS`` or a ``GeodesicGuidance``); it
    is re-aimed at ``goal`` and keeps its own (world) units. Default:
    ``GoalAttractor(goal, config.gain, config.max_speed * frame_scale)``.
    config.frame "field" (default): the metric applies k, beta, eps in the field's normalised
    units when the field stores a normalisation (``field_frame_scale``); "world": in world
    units (the behaviour before the frame existed).
    """
    config = config or PolicyConfig()
    if not callable(field):
        raise TypeError(f"field must be callable as field(x) with x (..., 3), got {type(field).__name__}")
    goal = jnp.asarray(goal)
    if goal.shape != (3,):
        raise ValueError(f"goal must have shape (3,), got {goal.shape}")
    concrete = numerics.concrete(goal)
    if concrete is not None and not np.all(np.isfinite(concrete)):
        raise ValueError(f"goal must be finite, got {concrete}")
    for name in ("k", "beta", "eps"):
        value = getattr(config, name)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"PolicyConfig.{name} must be finite and > 0, got {value}")
    dtype = goal.dtype if jnp.issubdtype(goal.dtype, jnp.floating) else jnp.result_type(float)
    goal = goal.astype(dtype)
    scale = field_frame_scale(field) if config.frame == "field" else None
    frame_scale = 1.0 if scale is None else scale.astype(dtype)
    if base is None:
        if scale is None:
            base = goal_attractor(goal, config.gain, config.max_speed)
        else:
            if not (config.gain > 0 and config.max_speed > 0):
                raise ValueError(
                    f"gain and max_speed must be > 0, got gain={config.gain}, max_speed={config.max_speed}"
                )
            base = GoalAttractor(goal, jnp.asarray(config.gain, dtype), config.max_speed * frame_scale)  # pyright: ignore[reportArgumentType]  (a Python float leaf acts as a scalar array)
    else:
        base = base.with_goal(goal)
    return MetricPolicy(
        field=field,
        base=base,
        k=jnp.asarray(config.k, dtype),
        beta=jnp.asarray(config.beta, dtype),
        eps=jnp.asarray(config.eps, dtype),
        frame_scale=frame_scale,
    )


def metric_tensor(policy: MetricPolicy, x: jax.Array) -> jax.Array:
    """G(x) = I + f_blow u u^T, (..., 3, 3) for x (..., 3); symmetric positive definite. The
    paper's two-sided metric: a policy with sides="approach" has no such G (a ValueError)."""
    if policy.sides != "both":
        raise ValueError(f"metric_tensor is the two-sided metric's; this policy has sides={policy.sides!r}")
    f, df = distance_and_gradient(policy.field, x)
    u, _ = safe_normalize(df)
    fb = blow_up(f / jnp.asarray(policy.frame_scale, f.dtype), policy.k, policy.beta, policy.eps)
    eye = jnp.eye(3, dtype=u.dtype)
    return eye + fb[..., None, None] * u[..., :, None] * u[..., None, :]


def qp_objective(metric: jax.Array, base_velocity: jax.Array, v: jax.Array) -> jax.Array:
    """1/2 v^T G v - v^T g_base, (...) for G (..., 3, 3) and g_base, v (..., 3)."""
    gv = jnp.einsum("...ij,...j->...i", metric, v)
    return 0.5 * jnp.sum(v * gv, -1) - jnp.sum(v * base_velocity, -1)


def qp_velocity(policy: MetricPolicy, x: jax.Array) -> jax.Array:
    """The QP's minimiser, by a dense solve of G v = g_base: (..., 3) for x (..., 3).

    The reference for the Sherman–Morrison form that ``MetricPolicy`` uses; agreement is
    limited by the conditioning of G (1 + f_blow), so compare where f_blow is moderate.
    """
    g = policy.base(x)
    return jnp.linalg.solve(metric_tensor(policy, x), g[..., None])[..., 0]


__all__ = [
    "FRAMES",
    "SIDES",
    "SIDE_SOFTNESS",
    "MetricPolicy",
    "PolicyConfig",
    "blow_up",
    "blow_up_logit",
    "distance_and_gradient",
    "field_frame_scale",
    "make_policy",
    "metric_tensor",
    "modulate",
    "modulation_weight",
    "qp_objective",
    "qp_velocity",
]
