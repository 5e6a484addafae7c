"""Exact nearest-neighbour distance targets d(q) = min_p |q − p|.

Two backends with the same answer (to float32 rounding):

* ``kdtree``: scipy cKDTree on the host, in float64. Best on the CPU, where XLA and the tree
  share the same cores anyway and the tree is O(log N) per query.
* ``brute``: chunked exhaustive search inside jit. Best on a GPU. It uses direct differences
  |q − p|², never the expansion |q|² − 2 q·p + |p|²: in float32 that expansion loses the
  small distances that matter most (hundreds of percent of error for d < 0.005), and on GPUs
  the matmul it invites may run in TF32, which is worse (PAPER_NOTES §5).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

POINT_BLOCK = 1024


def nearest_distance_brute(
    queries: jax.Array, points: jax.Array, block: int = 512, point_block: int | None = POINT_BLOCK
) -> jax.Array:
    """Distances (Q,) from queries (Q, 3) to their nearest point among points (N, 3).

    Memory is O(block · N); XLA fuses the difference, square, sum and min per block.
    point_block: the min over the points runs in two stages, over rows of ``point_block`` points
    and then over the rows (the points padded with copies of one point, which changes no nearest
    distance). The inner reduction then has the same length whatever N is: on an H200 a single
    min over 94 208 points took XLA 4 min 26 s to compile (EXPERIMENTS.md §5.5). ``None``: one
    min over all N. Both give bit-equal distances (a min is exact; each |q − p|² is the same sum).
    Rows of 1024 keep the padding small: on the 2-core CPU they cost the same as one min (9000
    points: 0.58 s against 0.59 s for 20 000 queries), rows of 4096 cost 45 % more there.
    """
    q_shape = queries.shape[:-1]
    q = queries.reshape(-1, 3)
    if point_block is not None and points.shape[0] > point_block:
        rows = _pad_rows(points, point_block).reshape(-1, point_block, 3)
    else:
        rows = points[None]  # one row of all N points: the one-stage min

    def nearest(qi):
        diff = qi[:, None, None, :] - rows[None, :, :, :]
        return jnp.min(jnp.min(jnp.sum(diff * diff, axis=-1), axis=-1), axis=-1)

    d2 = _blocked(nearest, q, block)
    return jnp.sqrt(d2).reshape(q_shape)


def _pad_rows(x, multiple: int):
    """``x`` (N, 3) with copies of its first row appended up to the next multiple of ``multiple``
    (``x`` itself when N already is one): a copy changes no nearest distance, to it or from it."""
    pad = (-x.shape[0]) % multiple
    return jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, x.shape[1]))]) if pad else x


def _blocked(fn, q: jax.Array, block: int) -> jax.Array:
    n = q.shape[0]
    out = jax.lax.map(fn, _pad_rows(q, block).reshape(-1, block, 3))
    return out.reshape(-1)[:n]


TARGET_ROWS_BUCKET = 4096


def pad_target_points(points, bucket: int = TARGET_ROWS_BUCKET):
    """``points`` (N, 3) with copies of its first row appended up to the next multiple of
    ``bucket``: the nearest distance to them is unchanged (a copy is no nearer than its
    original), and the brute-force search compiles once per bucket instead of once per cloud
    size. (A bucket alone did not keep each compile short: one min over 94 208 points still took
    4 min 26 s on an H200; the two-stage min of ``nearest_distance_brute`` does, EXPERIMENTS.md §5.5.)"""
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"target points must be a non-empty (N, 3) array, got shape {points.shape}")
    return _pad_rows(points, bucket)


class KDTreeTargets:
    """Host-side exact targets from a cKDTree built once over the training points (float64)."""

    def __init__(self, points: np.ndarray, workers: int = -1):
        self.tree = cKDTree(np.asarray(points, np.float64))
        self.workers = workers

    def __call__(self, queries) -> np.ndarray:
        q = np.asarray(queries, np.float64)
        d, _ = self.tree.query(q.reshape(-1, 3), k=1, workers=self.workers)
        return d.reshape(q.shape[:-1]).astype(np.float32)


@functools.partial(jax.jit, static_argnames=("block", "point_block"))
def brute_targets(
    queries: jax.Array, points: jax.Array, block: int = 512, point_block: int | None = POINT_BLOCK
) -> jax.Array:
    return nearest_distance_brute(queries, points, block, point_block)
