"""How good is a fitted field? Errors against exact nearest-neighbour distances.

All numbers are in the normalised frame (the cloud scaled into [-1, 1]), the frame of the
paper's hyperparameters; multiply distances by ``udf.scale`` for the cloud's own units.
The reference is the point set itself (scipy cKDTree, float64).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

from vger_jax.udf.model import UDF

BANDS = (("d<0.005", 0.0, 0.005), ("0.005<=d<0.02", 0.005, 0.02), ("d>=0.02", 0.02, np.inf))


@jax.jit
def _value_and_grad_normalized(udf: UDF, xn: jax.Array):
    return jax.vmap(jax.value_and_grad(udf.normalized))(xn)


def evaluate_normalized(udf: UDF, xn: np.ndarray, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """(f (Q,), ∇f (Q, 3)) of the network at normalised points xn (Q, 3), in chunks."""
    fs, gs = [], []
    xn = np.asarray(xn, np.float32)
    for i in range(0, len(xn), chunk):
        block = xn[i : i + chunk]
        pad = chunk - len(block)  # fixed shapes: one compile for every call (a fit's report makes three)
        if pad:
            block = np.concatenate([block, np.repeat(block[:1], pad, 0)])
        f, g = _value_and_grad_normalized(udf, jnp.asarray(block))
        fs.append(np.asarray(f)[: chunk - pad])
        gs.append(np.asarray(g)[: chunk - pad])
    return np.concatenate(fs), np.concatenate(gs)


def _error_stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"count": 0, "mean": None, "median": None, "p90": None}
    return {
        "count": int(err.size),
        "mean": float(err.mean()),
        "median": float(np.median(err)),
        "p90": float(np.percentile(err, 90)),
    }


def _query_report(f, g, q, tree: cKDTree, points: np.ndarray) -> dict:
    d, idx = tree.query(q.astype(np.float64), k=1, workers=-1)
    err = np.abs(f.astype(np.float64) - d)
    report: dict[str, Any] = {"all": _error_stats(err)}
    report["bands"] = {name: _error_stats(err[(d >= lo) & (d < hi)]) for name, lo, hi in BANDS}
    gnorm = np.linalg.norm(g.astype(np.float64), axis=-1)
    report["eikonal_abs"] = float(np.mean(np.abs(gnorm - 1.0)))
    report["eikonal_sq"] = float(np.mean((gnorm - 1.0) ** 2))
    direction = q - points[idx]
    dnorm = np.linalg.norm(direction, axis=-1)
    ok = (dnorm > 1e-6) & (gnorm > 1e-12)
    cos = np.sum(g[ok] * direction[ok], -1) / (gnorm[ok] * dnorm[ok])
    report["abs_cos_grad_vs_nn_direction"] = float(np.mean(np.abs(cos))) if ok.any() else None
    return report


def udf_accuracy(
    udf: UDF,
    points: np.ndarray,
    *,
    n_queries: int = 20_000,
    seed: int = 12345,
    sigma_min: float | None = None,
    sigma_max: float | None = None,
) -> dict:
    """Accuracy report of ``udf`` against the points (N, 3, user units) it should fit.

    Held-out queries are drawn two ways, with a seed the training never uses:
    ``training_distribution`` (surface points plus log-uniform noise, as in training) and
    ``uniform_box`` (uniform in [-1, 1]³). For each: mean / median / p90 of |f − d| overall
    and per band of true distance d (< 0.005, 0.005–0.02, ≥ 0.02), the eikonal residual
    (mean |‖∇f‖ − 1| and mean (‖∇f‖ − 1)²) and mean |cos(∇f, q − nn(q))|. Plus mean |f| on
    the surface points.
    """
    cfg = udf.config
    sigma_min = cfg.sigma_min if sigma_min is None else sigma_min
    sigma_max = cfg.sigma_max if sigma_max is None else sigma_max
    pts = (np.asarray(points, np.float64) - np.asarray(udf.center, np.float64)) / float(udf.scale)
    tree = cKDTree(pts)
    rng = np.random.default_rng(seed)
    centres = pts[rng.integers(0, len(pts), n_queries)]
    sigma = np.exp(rng.uniform(np.log(sigma_min), np.log(sigma_max), (n_queries, 1)))
    q_train = centres + sigma * rng.standard_normal((n_queries, 3))
    q_box = rng.uniform(-1.0, 1.0, (n_queries, 3))

    report = {
        "frame": "normalised [-1, 1]",
        "scale_to_user_units": float(udf.scale),
        "n_queries": n_queries,
        "seed": seed,
        "n_reference_points": len(pts),
    }
    for name, q in (("training_distribution", q_train), ("uniform_box", q_box)):
        f, g = evaluate_normalized(udf, q)
        report[name] = _query_report(f, g, q, tree, pts)
    n_surf = min(len(pts), n_queries)
    f_surf, _ = evaluate_normalized(udf, pts[rng.choice(len(pts), n_surf, replace=False)])
    report["surface_mean_abs_f"] = float(np.mean(np.abs(f_surf)))
    return report
