"""Isolated points (stereo outliers, flying pixels at depth edges) out of a cloud before a fit.

A flying pixel reads a depth between the two sides of an edge: a point in free space that no
surface explains. Its neighbours along the edge read other, independent depths, so it has few
points near it, while a surface sample has its neighbours at the sampling spacing. The test:
keep a point when at least ``min_neighbors`` other points lie within ``factor`` times the
cloud's median nearest-neighbour spacing.

``UDFConfig.quick`` runs it at ``factor`` = 4 only on an organised depth scan that lost its
pixel grid (NaN rows but no ``PointCloud.grid``, e.g. a scan saved as PLY; ``outlier_when =
"flattened"``): chosen by measurement on sensor-like scans (EXPERIMENTS.md, section 5.1), where
factor 3 also drops real points seen at grazing angles and factor 5 keeps too many flying
pixels. A scan with its grid gets the flying-pixel filter and plane smoothing on the grid
instead (``vger_jax.cloud.flying``; section 5.4): no density threshold separates flying pixels
from real sparse points, the grid does. On fused clouds it is off: there it drops real, sparse
points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)


def sparse_point_mask(points: np.ndarray, factor: float, min_neighbors: int = 3, workers: int = -1) -> np.ndarray:
    """(N,) bool, True for the points to keep (see the module docstring). points (N, 3)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) <= min_neighbors:
        return np.ones(len(pts), bool)
    tree = cKDTree(pts)
    d, _ = tree.query(pts, k=min_neighbors + 1, workers=workers)  # column 0 is the point itself
    spacing = float(np.median(d[:, 1]))
    return d[:, min_neighbors] <= factor * spacing


def sparse_filter_applies(when: str, has_nonfinite: bool, has_grid: bool) -> bool:
    """Whether ``outlier_when`` asks for the sparse-point filter on a cloud (the factor aside):
    "always"; "nonfinite": the cloud has NaN/inf rows (an organised scan); "flattened": it has
    them and no pixel grid (an organised scan with its grid gets ``vger_jax.cloud.flying``)."""
    if when == "always":
        return True
    if when == "nonfinite":
        return has_nonfinite
    if when == "flattened":
        return has_nonfinite and not has_grid
    raise ValueError(f"outlier_when must be always, nonfinite or flattened (got {when!r})")
