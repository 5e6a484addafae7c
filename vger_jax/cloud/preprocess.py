"""From a raw cloud to the UDF's training set: drop non-finite points, keep confident ones,
rescale to [-1, 1] (paper Sec. 4), subsample to |P| points (10 000 in Table A1); on an
organised scan, optionally drop flying pixels first (``vger_jax.cloud.flying``; not in the paper).

Each stage raises ``CloudError`` rather than return an empty cloud, naming itself and the
cloud's file, so a pipeline that fails says where.
"""

from __future__ import annotations

from typing import Literal, overload

import numpy as np

from vger_jax.cloud.carving import free_space_keep
from vger_jax.cloud.flying import depth_level_step, flying_pixel_mask, plane_smoothed_grid
from vger_jax.cloud.types import CloudError, PointCloud, Similarity, describe_source


def _require_points(cloud: PointCloud, stage: str) -> None:
    if len(cloud) == 0:
        raise CloudError(f"{describe_source(cloud.source)}: {stage} got an empty cloud")


def _finite_rows(cloud: PointCloud) -> np.ndarray:
    keep = np.asarray(np.isfinite(cloud.points).all(axis=1))
    if cloud.confidence is not None:
        keep &= np.isfinite(cloud.confidence)
    return keep


def drop_nonfinite(cloud: PointCloud) -> PointCloud:
    """Removes points with a NaN/inf coordinate or a NaN/inf confidence (e.g. the invalid
    pixels of an organised depth cloud). Returns ``cloud`` itself when nothing is removed."""
    _require_points(cloud, "drop_nonfinite")
    keep = _finite_rows(cloud)
    if keep.all():
        return cloud
    if not keep.any():
        raise CloudError(
            f"{describe_source(cloud.source)}: all {len(cloud)} points are non-finite "
            "(NaN or inf); none left after drop_nonfinite"
        )
    return cloud.select(keep)


def _confidence_threshold(cloud: PointCloud, threshold: float | None, percentile: float | None) -> float:
    where = describe_source(cloud.source)
    if (threshold is None) == (percentile is None):
        raise CloudError(
            f"{where}: filter_confidence takes exactly one of threshold or percentile "
            f"(got threshold={threshold}, percentile={percentile})"
        )
    if cloud.confidence is None:
        raise CloudError(f"{where}: filter_confidence needs per-point confidence; this cloud has none")
    if threshold is not None:
        return float(threshold)
    assert percentile is not None  # exactly one of the two, checked above
    if not 0.0 <= percentile <= 100.0:
        raise CloudError(f"{where}: confidence percentile must lie in [0, 100], got {percentile}")
    finite = cloud.confidence[np.isfinite(cloud.confidence)]
    if finite.size == 0:
        raise CloudError(f"{where}: no finite confidence values to take a percentile of")
    return float(np.percentile(finite.astype(np.float64), percentile))


def filter_confidence(
    cloud: PointCloud, *, threshold: float | None = None, percentile: float | None = None
) -> PointCloud:
    """Keeps points whose confidence is >= ``threshold``, or >= the ``percentile``-th
    percentile (0..100) of the cloud's finite confidences. Give exactly one of the two."""
    _require_points(cloud, "filter_confidence")
    cut = _confidence_threshold(cloud, threshold, percentile)
    assert cloud.confidence is not None  # _confidence_threshold raised otherwise
    keep = cloud.confidence >= cut
    if not keep.any():
        raise CloudError(
            f"{describe_source(cloud.source)}: no points left after filter_confidence: none of "
            f"{len(cloud)} has confidence >= {cut:.6g} (max {np.nanmax(cloud.confidence):.6g})"
        )
    return cloud if keep.all() else cloud.select(keep)


def normalize_cloud(cloud: PointCloud, *, margin: float = 1.0) -> tuple[PointCloud, Similarity]:
    """Rescales isotropically so the bounding box is centred at the origin and its longest
    half-side is ``margin``: every coordinate then lies in [-margin, margin] ⊆ [-1, 1].

    A cloud flat or collinear along some axis is fine (only the longest side matters);
    a cloud whose points all coincide has no scale and raises ``CloudError``.

    Returns:
      (normalised cloud, Similarity with ``to_normalized`` = the map just applied).
    """
    where = describe_source(cloud.source)
    _require_points(cloud, "normalize_cloud")
    if not 0.0 < margin <= 1.0:
        raise CloudError(f"{where}: normalize_cloud margin must lie in (0, 1], got {margin}")
    if not np.isfinite(cloud.points).all():
        raise CloudError(f"{where}: normalize_cloud got non-finite points; apply drop_nonfinite first")
    points = cloud.points.astype(np.float64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = float(np.max(hi - lo)) / 2.0
    if not half > 0.0:
        raise CloudError(
            f"{where}: all {len(cloud)} points are identical ({lo.tolist()}); "
            "normalize_cloud cannot scale a cloud of zero extent"
        )
    similarity = Similarity(center=(lo + hi) / 2.0, scale=half / margin)
    normalised = PointCloud(
        points=similarity.to_normalized(points).astype(np.float32),
        colors=cloud.colors,
        confidence=cloud.confidence,
        source=cloud.source,
        grid=cloud.grid,
    )
    return normalised, similarity


def farthest_point_indices(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Greedy farthest-point sampling: (n,) int64 indices into ``points`` (N, 3), in the order
    picked, beginning at ``start``; each next point is the one farthest from those so far.

    O(n N) in float32 with in-place numpy ops: about 0.5 ms per pick on 300 000 points.
    (open3d's tensor ``farthest_point_down_sample`` took 230 s for 300 000 -> 10 000 here,
    and the legacy one returns points, not indices.)
    """
    coords = np.ascontiguousarray(np.asarray(points, dtype=np.float32).T)  # (3, N)
    count = coords.shape[1]
    picked = np.empty(n, dtype=np.int64)
    nearest = np.full(count, np.inf, dtype=np.float32)  # squared distance to the picked set
    dist, tmp = np.empty(count, np.float32), np.empty(count, np.float32)
    j = int(start)
    for i in range(n):
        picked[i] = j
        np.subtract(coords[0], coords[0, j], out=dist)
        np.multiply(dist, dist, out=dist)
        for axis in (1, 2):
            np.subtract(coords[axis], coords[axis, j], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            dist += tmp
        np.minimum(nearest, dist, out=nearest)
        j = int(np.argmax(nearest))
    return picked


def subsample_cloud(
    cloud: PointCloud,
    n: int,
    *,
    method: Literal["uniform", "farthest"] = "uniform",
    seed: int = 0,
) -> PointCloud:
    """Picks ``n`` distinct points; a cloud of ``n`` points or fewer comes back whole.

    Args:
      n: points wanted, >= 1.
      method: ``"uniform"``: uniformly without replacement (``np.random.default_rng(seed)``),
        kept in file order. ``"farthest"``: farthest-point sampling from a start point drawn
        with the same generator, in the order picked (any prefix is itself well spread).
      seed: makes either method deterministic.
    """
    index = subsample_indices(cloud, n, method=method, seed=seed)
    return cloud if index is None else cloud.select(index)


def subsample_indices(
    cloud: PointCloud,
    n: int,
    *,
    method: Literal["uniform", "farthest"] = "uniform",
    seed: int = 0,
) -> np.ndarray | None:
    """The row indices ``subsample_cloud`` picks (see there), or None when it keeps the cloud
    whole (``n`` >= its size)."""
    where = describe_source(cloud.source)
    _require_points(cloud, "subsample_cloud")
    if int(n) != n or n < 1:
        raise CloudError(f"{where}: subsample_cloud needs n >= 1, got {n}")
    if method not in ("uniform", "farthest"):
        raise CloudError(f"{where}: unknown subsample method {method!r} (uniform or farthest)")
    n = int(n)
    if n >= len(cloud):
        return None
    rng = np.random.default_rng(seed)
    if method == "uniform":
        return np.sort(rng.choice(len(cloud), size=n, replace=False))
    if not np.isfinite(cloud.points).all():
        raise CloudError(f"{where}: farthest-point sampling got non-finite points; apply drop_nonfinite first")
    start = int(rng.integers(len(cloud)))
    return farthest_point_indices(cloud.points, n, start)


@overload
def prepare_cloud(
    cloud: PointCloud,
    *,
    n_points: int,
    confidence_threshold: float | None = ...,
    confidence_percentile: float | None = ...,
    method: Literal["uniform", "farthest"] = ...,
    seed: int = ...,
    flying_factor: float | None = ...,
    flying_min_support: int = ...,
    smooth_factor: float | None = ...,
    smooth_fit: str = ...,
    flying_ramps: bool = ...,
    flying_stretched: str = ...,
    carve_margin: float | None = ...,
    return_rows: Literal[False] = ...,
) -> tuple[PointCloud, Similarity, dict]: ...


@overload
def prepare_cloud(
    cloud: PointCloud,
    *,
    n_points: int,
    confidence_threshold: float | None = ...,
    confidence_percentile: float | None = ...,
    method: Literal["uniform", "farthest"] = ...,
    seed: int = ...,
    flying_factor: float | None = ...,
    flying_min_support: int = ...,
    smooth_factor: float | None = ...,
    smooth_fit: str = ...,
    flying_ramps: bool = ...,
    flying_stretched: str = ...,
    carve_margin: float | None = ...,
    return_rows: Literal[True],
) -> tuple[PointCloud, Similarity, dict, np.ndarray]: ...


def prepare_cloud(
    cloud: PointCloud,
    *,
    n_points: int,
    confidence_threshold: float | None = None,
    confidence_percentile: float | None = None,
    method: Literal["uniform", "farthest"] = "uniform",
    seed: int = 0,
    flying_factor: float | None = None,
    flying_min_support: int = 3,
    smooth_factor: float | None = None,
    smooth_fit: str = "affine",
    flying_ramps: bool = False,
    flying_stretched: str = "off",
    carve_margin: float | None = None,
    return_rows: bool = False,
) -> tuple[PointCloud, Similarity, dict] | tuple[PointCloud, Similarity, dict, np.ndarray]:
    """drop_nonfinite -> filter_confidence (when a threshold or percentile is given) ->
    normalize_cloud -> on an organised cloud (``cloud.grid``), computed on the pixel grid
    before any row is dropped (``vger_jax.cloud.flying``): plane smoothing (when
    ``smooth_factor`` is given: each point moved onto the surface fitted to its surface
    neighbours, ``smooth_fit`` as ``plane_smoothed_grid``'s ``fit``)
    and the flying-pixel filter (when ``flying_factor`` is given; ``flying_ramps``: keeping
    surfaces seen at a grazing angle; ``flying_stretched``: "single_view", "always" or "off",
    keeping stretched runs on a grid of one view, on every grid, or not; the support radius
    adds one depth level where the sensor's depths are quantized, ``flying.depth_level_step``,
    recorded per view under "depth_levels") and free-space carving (when ``carve_margin`` is given and
    the grid holds several views: points another view saw through, ``vger_jax.cloud.carving``)
    -> subsample_cloud.

    The bounding box is taken before smoothing, the flying-pixel filter and subsampling, so the
    map to [-1, 1] is that of every finite, confident point as given and does not depend on the
    seed. An unorganised cloud skips both grid stages. The returned dict records the count
    after each stage and the settings used, for metrics.json.

    Returns:
      (cloud of min(n_points, available) points in [-1, 1], Similarity world -> normalised,
       report dict), and with ``return_rows`` the (n,) indices of the input rows the returned
      points come from (in their order).
    """
    _require_points(cloud, "prepare_cloud")
    report: dict = {
        "source": cloud.source,
        "n_input": len(cloud),
        "n_requested": int(n_points),
        "confidence_threshold": None,
        "confidence_percentile": confidence_percentile,
        "subsample_method": method,
        "seed": int(seed),
        "flying_factor": None if flying_factor is None else float(flying_factor),
        "flying_min_support": int(flying_min_support),
        "flying_ramps": bool(flying_ramps),
        "flying_stretched": str(flying_stretched),
        "flying_filter": False,
        "n_flying_dropped": 0,
        "depth_levels": None,
        "smooth_factor": None if smooth_factor is None else float(smooth_factor),
        "smooth_fit": str(smooth_fit),
        "smoothed": False,
        "carve_margin": None if carve_margin is None else float(carve_margin),
        "carving": None,
        "n_carved": 0,
    }
    flying_keep = None
    if flying_factor is not None and cloud.grid is not None:
        if flying_stretched not in ("off", "single_view", "always"):
            raise CloudError(
                f"prepare_cloud: flying_stretched must be off, single_view or always, got {flying_stretched!r}"
            )
        stretched = flying_stretched == "always" or (flying_stretched == "single_view" and cloud.n_images == 1)
        levels = depth_level_step(cloud.grid_points())
        report["depth_levels"] = list(levels.views)
        flying_keep = flying_pixel_mask(
            cloud, flying_factor, flying_min_support, ramps=flying_ramps, stretched=stretched, level_step=levels.step
        )
        report["flying_filter"] = True
    smoothed_grid = None
    if smooth_factor is not None and cloud.grid is not None:
        smoothed_grid = plane_smoothed_grid(cloud.grid_points(), smooth_factor, fit=smooth_fit)
    carve_keep = None
    if carve_margin is not None and cloud.grid is not None and cloud.n_images > 1:
        carve_keep, report["carving"] = free_space_keep(cloud.grid_points(), carve_margin, smoothed_grid)
        carve_keep = carve_keep.reshape(-1)
    rows = np.flatnonzero(_finite_rows(cloud))  # the input rows still in ``current``
    current = drop_nonfinite(cloud)
    report["n_finite"] = len(current)
    if confidence_threshold is not None or confidence_percentile is not None:
        cut = _confidence_threshold(current, confidence_threshold, confidence_percentile)
        assert current.confidence is not None  # _confidence_threshold raised otherwise
        rows = rows[current.confidence >= cut]
        current = filter_confidence(current, threshold=cut)
        report["confidence_threshold"] = cut
    report["n_confident"] = len(current)
    current, similarity = normalize_cloud(current)
    if smoothed_grid is not None:
        smoothed = smoothed_grid.reshape(-1, 3)[rows]
        current = PointCloud(
            points=similarity.to_normalized(smoothed).astype(np.float32),
            colors=current.colors,
            confidence=current.confidence,
            source=current.source,
        )
        report["smoothed"] = True
    # The grid stages' pixel masks, in order; each count is of the rows it drops beyond the former.
    for grid_keep, count, stage in (
        (
            flying_keep,
            "n_flying_dropped",
            f"the flying-pixel filter (factor {flying_factor}, min_support {flying_min_support})",
        ),
        (carve_keep, "n_carved", "free-space carving"),
    ):
        if grid_keep is None:
            continue
        keep = grid_keep[rows]
        report[count] = int((~keep).sum())
        if not keep.any():
            raise CloudError(f"{describe_source(cloud.source)}: {stage} kept none of {len(current)} points")
        if not keep.all():
            current = current.select(keep)
            rows = rows[keep]
    index = subsample_indices(current, n_points, method=method, seed=seed)
    if index is not None:
        current, rows = current.select(index), rows[index]
    report["n_output"] = len(current)
    report["similarity"] = similarity.to_dict()
    if return_rows:
        return current, similarity, report, rows
    return current, similarity, report
