"""Free-space carving of a multi-view organised scan: drop the points another view saw through.

A depth sensor's return says more than "a surface is here": the space along the pixel's ray in
front of it is empty. A flying pixel of one view (a point between the near and the far side of
a depth edge) therefore often lies in space another view saw through, and a real surface point
never does, up to the sensor's noise (EXPERIMENTS.md 5.7: on the cabinet's ten sensor-like views
the five kept flying pixels that make all of the false obstacles are carved, and no real point).

The views are organised scans in one world frame, (V, H, W, 3) with NaN where there was no
return (``PointCloud.grid``, several views one after the other), with no camera given. Every
valid pixel (x, y) and its point X are a correspondence of a pinhole projection
(x, y, 1) ~ P (X, 1), so each view's 3 x 4 camera matrix P is fitted by the normalised direct
linear transform (Hartley & Zisserman, alg. 4.2) and accepted when its reprojection residual's
99th percentile is within ``PROJECTION_MAX_RESIDUAL_PX`` (a scan re-ordered or fused into the
grid is not a view: it is not used). With P's sign chosen so that the view's own points are in
front, w(X) = P3 · (X, 1) is the view's depth up to one positive scale, so comparisons of w
within a view need no decomposition of P.

A point X of view v is carved when some other view u projects it inside its image, in front of
its camera, and all nine pixels of the 3 x 3 window around that pixel have returns whose depth
exceeds X's by more than the relative margin: w_u(X) < (1 − margin) · min_window w_u. The
window keeps points near u's depth edges (where a pixel beside the projection may see the far
side); a pixel without a return says nothing, so a window with one is not used. The margin
covers the range noise (the suite's sensor model: σ = 0.3 % of z at 1 m, growing as z²).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter

from vger_jax.cloud.types import CloudError

# A view is used when the 99th percentile of its pixels' reprojection residual under the
# fitted projection is at most this many pixels (cloud/seen.py's test for one sensor-frame view).
PROJECTION_MAX_RESIDUAL_PX = 0.5
# Fewer valid pixels than this: no projection is fitted for the view.
MIN_VIEW_PIXELS = 100


def fit_view_projection(view: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(P (3, 4) float64, residual_px) of one organised view (H, W, 3), NaN where no return, or
    None when it has fewer than ``MIN_VIEW_PIXELS`` valid pixels. P maps (X, 1) to w (x, y, 1)
    with pixel coordinates x (column) and y (row) and w > 0 for most of the view's own points;
    residual_px: the 99th percentile of the reprojection error, pixels."""
    v = np.asarray(view, np.float64)
    if v.ndim != 3 or v.shape[-1] != 3:
        raise CloudError(f"free-space carving: a view must be (H, W, 3) points, got {v.shape}")
    valid = np.all(np.isfinite(v), axis=-1)
    if valid.sum() < MIN_VIEW_PIXELS:
        return None
    y, x = np.nonzero(valid)
    X = v[valid]
    uv = np.stack([x, y], axis=1).astype(np.float64)
    # Hartley normalisation of both sides.
    mx, mu = X.mean(0), uv.mean(0)
    sx = np.sqrt(3.0) / max(float(np.sqrt(((X - mx) ** 2).sum(1)).mean()), 1e-12)
    su = np.sqrt(2.0) / max(float(np.sqrt(((uv - mu) ** 2).sum(1)).mean()), 1e-12)
    Xn = np.c_[(X - mx) * sx, np.ones(len(X))]
    un = (uv - mu) * su
    zeros = np.zeros_like(Xn)
    rows_a = np.concatenate([Xn, zeros, -un[:, :1] * Xn], axis=1)
    rows_b = np.concatenate([zeros, Xn, -un[:, 1:] * Xn], axis=1)
    A = np.concatenate([rows_a, rows_b])
    _, _, vt = np.linalg.svd(A, full_matrices=False)
    Pn = vt[-1].reshape(3, 4)
    T = np.array([[su, 0, -su * mu[0]], [0, su, -su * mu[1]], [0, 0, 1.0]])
    U = np.eye(4)
    U[:3, :3] *= sx
    U[:3, 3] = -sx * mx
    P = np.linalg.inv(T) @ Pn @ U
    w = np.c_[X, np.ones(len(X))] @ P[2]
    if np.median(w) < 0:
        P = -P
        w = -w
    proj = (np.c_[X, np.ones(len(X))] @ P[:2].T) / w[:, None]
    residual = float(np.percentile(np.sqrt(((proj - uv) ** 2).sum(1)), 99))
    return P / np.abs(P[2, :3]).max(), residual


def free_space_keep(grid: np.ndarray, margin: float, points: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """((V, H, W) bool, report): True for the valid pixels no other view saw through (module
    docstring), False for carved pixels and pixels without a return. grid: (V, H, W, 3) points
    in one world frame as the sensor gave them (on their pixel rays: the projections are fitted
    to them), NaN where no return; margin in (0, 1): the relative depth margin; points: the
    same pixels' positions to test and to take the depths from (e.g. after plane smoothing,
    which moves points off their rays), default ``grid``. report: the views used (projection
    fitted and accepted), each view's residual and the number carved. With fewer than two
    usable views nothing is carved."""
    raw = np.asarray(grid, np.float64)
    if raw.ndim != 4 or raw.shape[-1] != 3:
        raise CloudError(f"free-space carving: the grid must be (V, H, W, 3) points, got {raw.shape}")
    g = raw if points is None else np.asarray(points, np.float64)
    if g.shape != raw.shape:
        raise CloudError(f"free-space carving: points {g.shape} must have the grid's shape {raw.shape}")
    if not (np.isfinite(margin) and 0.0 < margin < 1.0):
        raise CloudError(f"free-space carving: margin must be in (0, 1), got {margin}")
    n_views, h, w, _ = g.shape
    valid = np.all(np.isfinite(raw), axis=-1) & np.all(np.isfinite(g), axis=-1)
    fits = [fit_view_projection(raw[i]) for i in range(n_views)]
    residuals = [None if f is None else f[1] for f in fits]
    used = [i for i, f in enumerate(fits) if f is not None and f[1] <= PROJECTION_MAX_RESIDUAL_PX]
    carved = np.zeros((n_views, h, w), bool)
    report = {"n_views": n_views, "views_used": used, "residual_px": residuals, "margin": float(margin)}
    if len(used) < 2:
        report["n_carved"] = 0
        return valid.copy(), report
    homogeneous = np.concatenate([g, np.ones(g.shape[:-1] + (1,))], axis=-1)  # (V, H, W, 4)
    for u in used:
        P = fits[u][0]  # pyright: ignore[reportOptionalSubscript]  (u in used: fitted)
        own = homogeneous[u] @ P[2]  # (H, W) depth of u's own returns, up to scale
        depth = np.where(valid[u], own, np.inf)
        window_min = minimum_filter(depth, size=3, mode="constant", cval=np.inf)
        window_full = minimum_filter(valid[u].astype(np.uint8), size=3, mode="constant", cval=0).astype(bool)
        for v in range(n_views):
            if v == u:
                continue
            pts = homogeneous[v][valid[v]]  # (M, 4)
            proj = pts @ P.T
            wv = proj[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                col = np.rint(proj[:, 0] / wv)
                row = np.rint(proj[:, 1] / wv)
            inside = (wv > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
            ci, ri = col[inside].astype(np.int64), row[inside].astype(np.int64)
            seen_through = window_full[ri, ci] & (wv[inside] < (1.0 - margin) * window_min[ri, ci])
            flat = np.flatnonzero(valid[v].reshape(-1))[np.flatnonzero(inside)[seen_through]]
            carved[v].reshape(-1)[flat] = True
    report["n_carved"] = int(carved.sum())
    return valid & ~carved, report
