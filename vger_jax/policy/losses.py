"""Differentiable losses on batches of rollouts: reach the goal, keep clear, move little.

For a batch of B trajectories x_0..x_T (a ``Rollout``) towards goal g, with d_t = |x_t - g|
and f the obstacle distance (signed where the field knows inside from outside), the per-start
terms are

* ``terminal``    d_T, world units: where the trajectory ends;
* ``progress``    mean_t d_t, world units: how fast it gets there. A trajectory that stalls
  (stuck at a wall, or too slow for the horizon) still feels this term along the whole
  path, where the terminal term alone can be flat;
* ``clearance``   mean_t relu(m - f(x_t))^2 / m^2, dimensionless: zero while the trajectory
  keeps the margin m, quadratic (C^1) inside it, larger again inside a solid (signed f < 0);
* ``path_length`` sum_t |x_{t+1} - x_t|, world units (``Rollout.path_length``).

``rollout_loss`` is the weighted batch mean. The hinge is squared, so it is C^1 at the margin,
and the norms are differentiable except at the goal itself (where ``safe_norm`` gives 0): the
loss is as differentiable as the rollout, and ``jax.grad`` of it w.r.t. the start, the goal,
k, beta, the base-DS parameters or the field parameters needs nothing more.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.numerics import safe_norm
from vger_jax.policy.rollout import Rollout, rollout

TERMS = ("terminal", "progress", "clearance", "path_length")


@dataclasses.dataclass(frozen=True)
class RolloutLossConfig:
    """Weights of the terms (see the module docstring) and the clearance margin."""

    terminal: float = 1.0  # weight of d_T, 1 / world unit
    progress: float = 1.0  # weight of mean_t d_t, 1 / world unit
    clearance: float = 10.0  # weight of the dimensionless clearance hinge
    path_length: float = 0.05  # weight of the path length, 1 / world unit
    margin: float = 0.02  # m: clearance below which the hinge acts, world units

    def __post_init__(self):
        errors = [
            f"{name} must be finite and >= 0 (got {getattr(self, name)})"
            for name in TERMS
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0)
        ]
        if not (np.isfinite(self.margin) and self.margin > 0):
            errors.append(f"margin must be finite and > 0 (got {self.margin})")
        if errors:
            raise ValueError("invalid RolloutLossConfig: " + "; ".join(errors))


def _distance(field: Any, x: jax.Array) -> jax.Array:
    """Signed distance where the field has ``signed`` (penetration is penalised), else f."""
    return field.signed(x) if hasattr(field, "signed") else field(x)


def rollout_loss_terms(result: Rollout, goal: jax.Array, field: Any, *, margin: float) -> dict[str, jax.Array]:
    """The four per-start terms, each (B,) (or () for an unbatched rollout).

    result: a ``Rollout`` with trajectories (B, T+1, 3); goal (3,) world units; field: the
    distance field the clearance is measured in (the policy's own, or a reference one);
    margin: world units, > 0.
    """
    traj = result.trajectories
    d = safe_norm(traj - jnp.asarray(goal, traj.dtype))
    f = _distance(field, traj).astype(traj.dtype)
    hinge = jax.nn.relu(margin - f) / margin
    return {
        "terminal": d[..., -1],
        "progress": jnp.mean(d, -1),
        "clearance": jnp.mean(hinge * hinge, -1),
        "path_length": result.path_length,
    }


def combine_terms(terms: dict[str, jax.Array], config: RolloutLossConfig) -> jax.Array:
    """The weighted sum of the terms, averaged over the batch: a scalar."""
    return jnp.mean(sum(getattr(config, name) * terms[name] for name in TERMS))


def rollout_loss(
    policy,
    start: jax.Array,
    *,
    steps: int,
    dt: float,
    config: RolloutLossConfig | None = None,
    field: Any | None = None,
    integrator: str = "euler",
    remat_chunk: int | None = None,
    goal_tolerance: float = 0.0,
) -> tuple[jax.Array, tuple[dict[str, jax.Array], Rollout]]:
    """Rolls ``policy`` out from ``start`` (B, 3) and returns (loss, (terms, rollout)).

    Shaped for ``jax.value_and_grad(..., has_aux=True)``. field: where the clearance is
    measured (default: ``policy.field``). goal_tolerance defaults to 0: the hold-still mask
    of ``rollout`` then never switches, so the loss has no jump where a trajectory enters the
    goal ball. The other arguments are ``rollout``'s.
    """
    config = config or RolloutLossConfig()
    result = rollout(
        policy, start, steps=steps, dt=dt, integrator=integrator, goal_tolerance=goal_tolerance, remat_chunk=remat_chunk
    )
    terms = rollout_loss_terms(result, policy.goal, policy.field if field is None else field, margin=config.margin)
    return combine_terms(terms, config), (terms, result)


__all__ = ["TERMS", "RolloutLossConfig", "combine_terms", "rollout_loss", "rollout_loss_terms"]
