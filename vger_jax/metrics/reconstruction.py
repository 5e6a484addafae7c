"""Reconstruction metrics (paper Sec. 4): rescale to [-1, 1], align with ICP, Chamfer distance.

For point sets P1 (estimate) and P2 (reference) the paper's Chamfer distance is

    D(P1, P2) = mean_{x in P1} min_{y in P2} |x - y|  +  mean_{y in P2} min_{x in P1} |y - x|

with L2 norms, not squared. Its two terms are reported separately as well:

* accuracy = mean_{x in P1} min_y |x - y|: how far the estimate's points are from the true
  surface (points in free space, e.g. monocular "frustum tails", raise it);
* completeness = mean_{y in P2} min_x |y - x|: how much of the true surface the estimate
  misses (the far side of objects, missing from one view, raises it).

The protocol of ``reconstruction_error``:

1. Rescale. ``normalization="reference"`` (default) applies the *reference's* normalisation
   (``vger_jax.cloud.normalize_cloud``: bounding box centred, longest half-side 1) to both
   clouds, which keeps an estimate that lives in the reference's metric frame at its true
   scale (the synthetic backends do). ``normalization="each"`` rescales each cloud by its
   own bounding box, the literal reading of the paper, needed for real models whose output
   has an arbitrary scale; a partial estimate then gets stretched to [-1, 1].
2. Align. Point-to-point ICP (open3d ``registration_icp``) moves the estimate onto the
   reference, starting from the identity (both clouds are assumed roughly aligned already:
   the estimates share the input camera's world frame), with correspondences up to
   ``max_correspondence_distance`` (normalised units) and at most ``max_iterations``.
   ``icp=False`` skips it.
3. Score. Nearest neighbours by a KD-tree (scipy ``cKDTree``), exact Euclidean distances.

Clouds larger than ``max_points`` are first subsampled uniformly at random (seeded), which
changes the score by well under 1e-3 at the default 20 000 points.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

from vger_jax._env import import_open3d
from vger_jax.cloud import PointCloud, normalize_cloud

# ICP defaults, in normalised units ([-1, 1] scene): correspondences within 2.5 % of the
# scene's extent, enough for the misalignments left by a reconstructor sharing the frame.
ICP_MAX_CORRESPONDENCE = 0.05
ICP_MAX_ITERATIONS = 50
MAX_POINTS = 20_000


@dataclasses.dataclass(frozen=True)
class ChamferResult:
    """Chamfer distance and its two one-sided terms (same units as the points)."""

    chamfer: float  # accuracy + completeness
    accuracy: float  # mean over estimate points of the distance to the reference
    completeness: float  # mean over reference points of the distance to the estimate


def nearest_distances(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) Euclidean distance from each query (M, 3) to its nearest point of ``points`` (N, 3)."""
    queries = np.asarray(queries, np.float64)
    points = np.asarray(points, np.float64)
    if len(points) == 0 or len(queries) == 0:
        raise ValueError(f"nearest_distances needs non-empty clouds, got {len(queries)} and {len(points)} points")
    d, _ = cKDTree(points).query(queries, k=1)
    return d


def chamfer_distance(estimate: np.ndarray, reference: np.ndarray) -> ChamferResult:
    """The paper's Chamfer distance between (M, 3) and (N, 3) points (no rescaling)."""
    accuracy = float(np.mean(nearest_distances(estimate, reference)))
    completeness = float(np.mean(nearest_distances(reference, estimate)))
    return ChamferResult(chamfer=accuracy + completeness, accuracy=accuracy, completeness=completeness)


@dataclasses.dataclass(frozen=True)
class ICPResult:
    """transformation: (4, 4) rigid map applied to the source; fitness: fraction of source
    points with a correspondence; inlier_rmse: RMS distance of those correspondences."""

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float


def icp_align(
    source: np.ndarray,
    target: np.ndarray,
    *,
    max_correspondence_distance: float = ICP_MAX_CORRESPONDENCE,
    max_iterations: int = ICP_MAX_ITERATIONS,
    init: np.ndarray | None = None,
) -> tuple[np.ndarray, ICPResult]:
    """Point-to-point ICP of ``source`` (M, 3) onto ``target`` (N, 3) with open3d.

    Starts from ``init`` (4, 4), default identity; stops after ``max_iterations`` or when
    fitness and RMSE change by less than 1e-6 (open3d's defaults).
    Returns (source moved by the transformation (M, 3), ICPResult).
    """
    o3d = import_open3d()
    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(source, np.float64)))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(target, np.float64)))
    init = np.eye(4) if init is None else np.asarray(init, np.float64)
    result = reg.registration_icp(
        src,
        tgt,
        max_correspondence_distance,
        init,
        reg.TransformationEstimationPointToPoint(with_scaling=False),
        reg.ICPConvergenceCriteria(max_iteration=int(max_iterations)),
    )
    T = np.asarray(result.transformation, np.float64)
    moved = np.asarray(source, np.float64) @ T[:3, :3].T + T[:3, 3]
    return moved, ICPResult(transformation=T, fitness=float(result.fitness), inlier_rmse=float(result.inlier_rmse))


@dataclasses.dataclass(frozen=True)
class ReconstructionScore:
    """The outcome of ``reconstruction_error`` (normalised units unless said otherwise)."""

    chamfer: float
    accuracy: float
    completeness: float
    normalization: str
    icp_transformation: np.ndarray  # (4, 4) in normalised units (identity when ICP was skipped)
    icp_fitness: float
    icp_inlier_rmse: float
    n_estimate: int  # points scored (after subsampling)
    n_reference: int

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["icp_transformation"] = np.asarray(self.icp_transformation).tolist()
        return d


def _subsample(points: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    if len(points) <= max_points:
        return points
    return points[rng.choice(len(points), max_points, replace=False)]


def _normalize(points: np.ndarray):
    _, similarity = normalize_cloud(PointCloud(points=points))
    return similarity


def reconstruction_error(
    estimate: np.ndarray,
    reference: np.ndarray,
    *,
    normalization: str = "reference",
    icp: bool = True,
    max_correspondence_distance: float = ICP_MAX_CORRESPONDENCE,
    max_iterations: int = ICP_MAX_ITERATIONS,
    max_points: int = MAX_POINTS,
    seed: int = 0,
) -> ReconstructionScore:
    """The paper's protocol (module docstring): rescale, ICP-align, Chamfer.

    Args:
      estimate: (M, 3) reconstructed points, world units (non-finite rows are dropped).
      reference: (N, 3) ground-truth points, world units.
      normalization: "reference" or "each" (see the module docstring).
      icp: align with ICP before scoring.
      max_points: subsample each cloud to at most this many points (seeded by ``seed``).
    """
    if normalization not in ("reference", "each"):
        raise ValueError(f"normalization must be 'reference' or 'each', got {normalization!r}")
    estimate = np.asarray(estimate, np.float64)
    reference = np.asarray(reference, np.float64)
    estimate = estimate[np.all(np.isfinite(estimate), axis=1)]
    if len(estimate) == 0 or len(reference) == 0:
        raise ValueError(
            f"reconstruction_error needs non-empty clouds, got {len(estimate)} and {len(reference)} points"
        )
    rng = np.random.default_rng(seed)
    estimate = _subsample(estimate, max_points, rng)
    reference = _subsample(reference, max_points, rng)
    ref_similarity = _normalize(reference)
    est_similarity = ref_similarity if normalization == "reference" else _normalize(estimate)
    ref_n = ref_similarity.to_normalized(reference)
    est_n = est_similarity.to_normalized(estimate)
    if icp:
        est_n, result = icp_align(
            est_n, ref_n, max_correspondence_distance=max_correspondence_distance, max_iterations=max_iterations
        )
    else:
        result = ICPResult(transformation=np.eye(4), fitness=float("nan"), inlier_rmse=float("nan"))
    score = chamfer_distance(est_n, ref_n)
    return ReconstructionScore(
        chamfer=score.chamfer,
        accuracy=score.accuracy,
        completeness=score.completeness,
        normalization=normalization,
        icp_transformation=result.transformation,
        icp_fitness=result.fitness,
        icp_inlier_rmse=result.inlier_rmse,
        n_estimate=len(est_n),
        n_reference=len(ref_n),
    )
