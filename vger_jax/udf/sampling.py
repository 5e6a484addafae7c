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
    return (
        jax.random.fold_in(root, 0),
        jax.random.fold_in(root, _SURFACE_STREAM),
        jax.random.fold_in(root, _NOISE_STREAM),
    )


def surface_indices(key: jax.Array, step: jax.Array, n: int, batch: int, steps_per_epoch: int) -> jax.Array:
    """Indices (batch,) of the surface minibatch at ``step``."""
    if n < batch:
        return jax.random.randint(jax.random.fold_in(key, step), (batch,), 0, n)
    epoch, within = jnp.divmod(step, steps_per_epoch)
    perm = jax.random.permutation(jax.random.fold_in(key, epoch), n)
    return jax.lax.dynamic_slice(perm, (within * batch,), (batch,))


def _log(v):
    # Python numbers keep the float64 log of the original code; arrays (a sweep's traced σ) take jnp.
    return math.log(v) if isinstance(v, (int, float)) else jnp.log(v)


def noisy_queries(
    key: jax.Array, surface: jax.Array, per_point: int, sigma_min: float | jax.Array, sigma_max: float | jax.Array
) -> jax.Array:
    """Queries (B_s·per_point, 3) around surface points (B_s, 3), log-uniform σ per query.
    σ_min, σ_max: floats, or () arrays (traced in a hyperparameter sweep)."""
    centres = jnp.repeat(surface, per_point, axis=0)
    k_sigma, k_eps = jax.random.split(key)
    log_sigma = jax.random.uniform(k_sigma, (centres.shape[0], 1), centres.dtype, _log(sigma_min), _log(sigma_max))
    eps = jax.random.normal(k_eps, centres.shape, centres.dtype)
    return centres + jnp.exp(log_sigma) * eps


def sample_step(
    points: jax.Array,
    step: jax.Array,
    surface_key: jax.Array,
    noise_key: jax.Array,
    *,
    surface_batch: int,
    steps_per_epoch: int,
    queries_per_point: int,
    far_fraction: float,
    sigma_min: float | jax.Array,
    sigma_max: float | jax.Array,
    box_margin: float | jax.Array,
) -> Batches:
    """The batch of one step: surface (B_s, 3), queries (B_q, 3). points (N, 3), normalised.

    The shape settings (batch sizes, ``far_fraction``) are static; the keys and σ_min, σ_max,
    box_margin may be traced arrays, so a sweep can ``vmap`` this over seeds and noise scales.
    """
    idx = surface_indices(surface_key, step, points.shape[0], surface_batch, steps_per_epoch)
    surface = points[idx]
    k_step = jax.random.fold_in(noise_key, step)
    queries = noisy_queries(k_step, surface, queries_per_point, sigma_min, sigma_max)
    n_far = int(round(far_fraction * queries.shape[0]))
    if n_far:
        far = jax.random.uniform(jax.random.fold_in(k_step, 1), (n_far, 3), queries.dtype, -box_margin, box_margin)
        queries = jnp.concatenate([queries[: queries.shape[0] - n_far], far])
    return Batches(surface, queries)


def sample_chunk(points: jax.Array, config: UDFConfig, first_step: jax.Array, n_steps: int) -> Batches:
    """Batches for steps first_step … first_step + n_steps − 1. points (N, 3), normalised."""
    _, k_surf, k_noise = stream_keys(config.seed)

    def one(step):
        return sample_step(
            points,
            step,
            k_surf,
            k_noise,
            surface_batch=config.surface_batch,
            steps_per_epoch=config.steps_per_epoch,
            queries_per_point=config.queries_per_point,
            far_fraction=config.far_fraction,
            sigma_min=config.sigma_min,
            sigma_max=config.sigma_max,
            box_margin=config.box_margin,
        )

    steps = first_step + jnp.arange(n_steps)
    return jax.vmap(one)(steps)
