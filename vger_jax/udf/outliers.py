"""Isolated points (stereo outliers, flying pixels at depth edges) out of a cloud before a fit.

A flying pixel reads a depth between the two sides of an edge: a point in free space that no
surface explains. Its neighbours along the edge read other, independent depths, so it has few
points near it, while a surface sample has its neighbours at the sampling spacing. The test:
keep a point when at least ``min_neighbors`` other points lie within ``factor`` times the
cloud's median nearest-neighbour spacing.

``UDFConfig.quick`` runs it at ``factor`` = 4 on organised depth scans only (clouds with NaN
rows; ``outlier_when = "nonfinite"``): chosen by measurement on sensor-like scans (EXPERIMENTS.md,
section 5.1), where factor 3 also drops real points seen at grazing angles and factor 5 keeps
too many flying pixels. On fused clouds it is off: there it drops real, sparse points.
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
