"""Training batches: surface minibatches and multi-scale noisy queries (Sec. 3.2).

Every batch is a pure function of (points, seed, step), so a fit is deterministic and a
resumed fit draws exactly the batches an uninterrupted one would have drawn.

* Surface batch B_s: epoch e visits a permutation of P in ``steps_per_epoch`` slices of
  |B_s|. A cloud smaller than |B_s| is drawn with replacement (``fit_udf`` says so).
* Queries: q = p + σ ε with ε ~ N(0, I) and log σ ~ U(log σ_min, log σ_max).
* Optionally (``far_fraction`` > 0, not in the paper) a share of the queries is uniform in a
  box around the scene, so the field is also taught far from every surface.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from vger_jax.udf.config import UDFConfig

_SURFACE_STREAM = 1
_NOISE_STREAM = 2


class Batches(NamedTuple):
    """A chunk of S steps. surface (S, B_s, 3); queries (S, B_q, 3)."""

    surface: jax.Array
    queries: jax.Array


def stream_keys(seed: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(init key, surface key, noise key): independent streams from one seed."""
    root = jax.random.key(seed)
    return (jax.random.fold_in(root, 0), jax.random.fold_in(root, _SURFACE_STREAM),
            jax.random.fold_in(root, _NOISE_STREAM))


def surface_indices(key: jax.Array, step: jax.Array, n: int, batch: int, steps_per_epoch: int) -> jax.Array:
    """Indices (batch,) of the surface minibatch at ``step``."""
    if n < batch:
        return jax.random.randint(jax.random.fold_in(key, step), (batch,), 0, n)
    epoch, within = jnp.divmod(step, steps_per_epoch)
    perm = jax.random.permutation(jax.random.fold_in(key, epoch), n)
    return jax.lax.dynamic_slice(perm, (within * batch,), (batch,))


def noisy_queries(key: jax.Array, surface: jax.Array, per_point: int, sigma_min: float,
                  sigma_max: float) -> jax.Array:
    """Queries (B_s·per_point, 3) around surface points (B_s, 3), log-uniform σ per query."""
    centres = jnp.repeat(surface, per_point, axis=0)
    k_sigma, k_eps = jax.random.split(key)
    log_sigma = jax.random.uniform(k_sigma, (centres.shape[0], 1), centres.dtype,
                                   math.log(sigma_min), math.log(sigma_max))
    eps = jax.random.normal(k_eps, centres.shape, centres.dtype)
    return centres + jnp.exp(log_sigma) * eps


def sample_chunk(points: jax.Array, config: UDFConfig, first_step: jax.Array, n_steps: int) -> Batches:
    """Batches for steps first_step … first_step + n_steps − 1. points (N, 3), normalised."""
    _, k_surf, k_noise = stream_keys(config.seed)
    n = points.shape[0]

    def one(step):
        idx = surface_indices(k_surf, step, n, config.surface_batch, config.steps_per_epoch)
        surface = points[idx]
        k_step = jax.random.fold_in(k_noise, step)
        queries = noisy_queries(k_step, surface, config.queries_per_point, config.sigma_min, config.sigma_max)
        n_far = int(round(config.far_fraction * queries.shape[0]))
        if n_far:
            far = jax.random.uniform(jax.random.fold_in(k_step, 1), (n_far, 3), queries.dtype,
                                     -config.box_margin, config.box_margin)
            queries = jnp.concatenate([queries[: queries.shape[0] - n_far], far])
        return Batches(surface, queries)

    steps = first_step + jnp.arange(n_steps)
    return jax.vmap(one)(steps)
