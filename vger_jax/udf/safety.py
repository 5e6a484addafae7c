"""Can a policy trust the field? False and missed obstacles against the full cloud or the exact geometry.

A mean error hides the one place where a robot stops. What counts for the policy is
where the field reads much *less* than the truth (a false obstacle: the robot stalls in free
space) and where it reads *more* near a real surface (a missed obstacle: the robot hits it).

Queries, in the fit's normalised frame (the cloud scaled into [-1, 1], the frame of the
thresholds):

* ``box``: ``n_box`` points uniform in [-1, 1]³;
* ``near``: ``n_near`` points p + σ ε around points p of the full reference cloud, ε ~ N(0, I),
  σ log-uniform in [``near_sigma_min``, ``near_sigma_max``].

Truth d: the distance to the FULL reference cloud (every finite point the fit was given, not
the |P| it trained on; scipy cKDTree in float64), or an exact distance callable (a synthetic
scene's geometry). Rates:

* false-obstacle rate: among box queries with d >= ``false_min_distance``, the share with
  f < ``false_ratio`` · d;
* phantoms: the number of box queries with d >= ``phantom_min_distance`` and
  f < ``phantom_max_value``;
* missed-obstacle rate: among near queries with d <= ``missed_max_distance``, the share with
  f > d + ``missed_margin``;
* the worst under-read (max d − f) and over-read (max f − d) over all queries, with where
  they are (world coordinates).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

FieldFn = Callable[[jax.Array], jax.Array]  # normalised points (B, 3) -> distances (B,), normalised units


@dataclasses.dataclass(frozen=True)
class SafetyThresholds:
    """The issue-14 definitions; distances in normalised units."""

    n_box: int = 100_000  # uniform queries in [-1, 1]³
    n_near: int = 100_000  # queries around reference points
    near_sigma_min: float = 0.001  # log-uniform noise scale of the near queries
    near_sigma_max: float = 0.02
    false_min_distance: float = 0.05  # a false obstacle needs d >= this ...
    false_ratio: float = 0.5  # ... and f < false_ratio · d
    phantom_min_distance: float = 0.1  # a phantom: d >= this and ...
    phantom_max_value: float = 0.02  # ... f < this
    missed_max_distance: float = 0.02  # a missed obstacle: d <= this and ...
    missed_margin: float = 0.02  # ... f > d + this
    seed: int = 2024  # query stream; training never uses it
    max_marks: int = 5000  # at most this many false / missed points kept for figures

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, eq=False)
class SafetyReport:
    """False/missed-obstacle statistics of one field (see the module docstring).

    Distances in normalised units (× ``scale`` for the cloud's units); locations in world
    coordinates. ``false_points`` (K, 3) and ``missed_points`` (M, 3), world coordinates,
    are (at most ``thresholds.max_marks`` of) the offending queries, for figures.
    """

    truth: str  # "cloud" (distance to the full reference cloud) or "exact"
    n_reference_points: int | None
    scale: float
    thresholds: SafetyThresholds
    n_false_candidates: int  # box queries with d >= false_min_distance
    n_false: int
    n_phantom_candidates: int  # box queries with d >= phantom_min_distance
    n_phantom: int
    n_missed_candidates: int  # near queries with d <= missed_max_distance
    n_missed: int
    worst_under_read: float  # max (d − f)
    worst_under_read_at: tuple[float, float, float]
    worst_under_read_d: float
    worst_over_read: float  # max (f − d)
    worst_over_read_at: tuple[float, float, float]
    worst_over_read_d: float
    box_mean_abs_error: float
    near_mean_abs_error: float
    false_points: np.ndarray = dataclasses.field(repr=False)
    missed_points: np.ndarray = dataclasses.field(repr=False)

    @property
    def false_obstacle_rate(self) -> float:
        return self.n_false / max(self.n_false_candidates, 1)

    @property
    def missed_obstacle_rate(self) -> float:
        return self.n_missed / max(self.n_missed_candidates, 1)

    def meets(self, max_false_rate: float = 1e-3, max_phantoms: int = 0, max_missed_rate: float = 1e-3) -> bool:
        """The issue-14 targets: <= 0.1 % false, no phantom, <= 0.1 % missed."""
        return (
            self.false_obstacle_rate <= max_false_rate
            and self.n_phantom <= max_phantoms
            and self.missed_obstacle_rate <= max_missed_rate
        )

    def to_dict(self) -> dict:
        out = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in ("false_points", "missed_points", "thresholds")
        }
        out["thresholds"] = self.thresholds.to_dict()
        out["false_obstacle_rate"] = self.false_obstacle_rate
        out["missed_obstacle_rate"] = self.missed_obstacle_rate
        out["meets_targets"] = self.meets()
        out["frame"] = "distances normalised ([-1, 1] box), locations world"
        for k in ("worst_under_read_at", "worst_over_read_at"):
            out[k] = list(out[k])
        return out


def evaluate_field(field_n: FieldFn, xn: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """f (Q,) float64 of ``field_n`` at normalised points xn (Q, 3), in fixed-size chunks (one compile)."""
    fn = jax.jit(field_n)
    xn = np.asarray(xn, np.float32)
    out = np.empty(len(xn), np.float64)
    for i in range(0, len(xn), chunk):
        block = xn[i : i + chunk]
        n = len(block)
        if n < chunk and len(xn) > chunk:
            block = np.concatenate([block, np.repeat(block[:1], chunk - n, 0)])
        out[i : i + n] = np.asarray(fn(jnp.asarray(block)), np.float64)[:n]
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class SafetyQueries:
    """The queries of a safety report and their true distances (normalised frame), computed
    once per (cloud, truth, thresholds) and reusable for any number of fields of that cloud."""

    box: np.ndarray  # (n_box, 3)
    near: np.ndarray  # (n_near, 3)
    d_box: np.ndarray  # (n_box,) float64
    d_near: np.ndarray  # (n_near,) float64
    truth: str  # "cloud" or "exact"
    n_reference_points: int
    thresholds: SafetyThresholds


# A KD-tree over a dense surface cloud answers far queries slowly; big leaves halve the time
# (measured, 304 000 points, uniform box queries: leafsize 16: 1.5 ms a query, 256: 0.6 ms).
TRUTH_LEAFSIZE = 256


def safety_queries(
    reference_n: np.ndarray,
    *,
    center=None,
    scale: float = 1.0,
    true_distance: Callable[[np.ndarray], np.ndarray] | None = None,
    thresholds: SafetyThresholds | None = None,
) -> SafetyQueries:
    """Draws the box and near queries around ``reference_n`` (N, 3, normalised) and takes their
    true distances: to ``reference_n`` (cKDTree, float64) or ``true_distance`` (world points
    (M, 3) -> world distances (M,), optionally signed: negative ones, inside solids, are left
    out; the frame is x = center + scale · x_n)."""
    th = thresholds or SafetyThresholds()
    reference_n = np.asarray(reference_n, np.float64)
    if reference_n.ndim != 2 or reference_n.shape[1] != 3 or len(reference_n) == 0:
        raise ValueError(f"safety_queries: reference cloud must be (N, 3) with N >= 1, got {reference_n.shape}")
    center = np.zeros(3) if center is None else np.asarray(center, np.float64)
    scale = float(scale)
    rng = np.random.default_rng(th.seed)
    box = rng.uniform(-1.0, 1.0, (th.n_box, 3))
    centres = reference_n[rng.integers(0, len(reference_n), th.n_near)]
    sigma = np.exp(rng.uniform(np.log(th.near_sigma_min), np.log(th.near_sigma_max), (th.n_near, 1)))
    near = centres + sigma * rng.standard_normal((th.n_near, 3))
    if true_distance is None:
        tree = cKDTree(reference_n, leafsize=TRUTH_LEAFSIZE)
        truth = lambda q: tree.query(q, k=1, workers=-1)[0]
    else:
        truth = lambda q: np.asarray(true_distance(center + scale * q), np.float64).reshape(-1) / scale
    d_box, d_near = truth(box), truth(near)
    # A signed truth marks the inside of solids (< 0): no robot is there, and no camera sees
    # the faces it is near (a slab's underside), so those queries are left out.
    free_box, free_near = d_box >= 0, d_near >= 0
    return SafetyQueries(
        box=box[free_box],
        near=near[free_near],
        d_box=d_box[free_box],
        d_near=d_near[free_near],
        truth="cloud" if true_distance is None else "exact",
        n_reference_points=len(reference_n),
        thresholds=th,
    )


def field_safety(
    field_n: FieldFn,
    reference_n: np.ndarray | None = None,
    *,
    center,
    scale: float,
    true_distance: Callable[[np.ndarray], np.ndarray] | None = None,
    thresholds: SafetyThresholds | None = None,
    queries: SafetyQueries | None = None,
) -> SafetyReport:
    """The safety report of a field given in the normalised frame.

    Args:
      field_n: normalised points (B, 3) -> f (B,) in normalised units (jit-able).
      reference_n: (N, 3) the full reference cloud, normalised (x_n = (x − center) / scale):
        near queries are drawn around it and, without ``true_distance``, it is the truth.
      center, scale: the normalisation (user units).
      true_distance: optional exact distance, WORLD points (M, 3) -> distances (M,) in world
        units; replaces the cloud as the truth. It may be signed (a synthetic scene's
        ``signed_distance``): queries inside solids (< 0) are left out.
      queries: precomputed ``safety_queries`` (then reference_n, true_distance and thresholds
        are not used).
    """
    center = np.asarray(center, np.float64)
    scale = float(scale)
    if queries is None:
        if reference_n is None:
            raise ValueError("field_safety: give reference_n or queries")
        queries = safety_queries(
            reference_n, center=center, scale=scale, true_distance=true_distance, thresholds=thresholds
        )
    th = queries.thresholds
    box, near, d_box, d_near = queries.box, queries.near, queries.d_box, queries.d_near
    f_box, f_near = evaluate_field(field_n, box), evaluate_field(field_n, near)

    false_cand = d_box >= th.false_min_distance
    false_hit = false_cand & (f_box < th.false_ratio * d_box)
    phantom_cand = d_box >= th.phantom_min_distance
    phantom_hit = phantom_cand & (f_box < th.phantom_max_value)
    missed_cand = d_near <= th.missed_max_distance
    missed_hit = missed_cand & (f_near > d_near + th.missed_margin)

    q_all = np.concatenate([box, near])
    d_all, f_all = np.concatenate([d_box, d_near]), np.concatenate([f_box, f_near])
    under, over = int(np.argmax(d_all - f_all)), int(np.argmax(f_all - d_all))
    world = lambda q: center + scale * q
    return SafetyReport(
        truth=queries.truth,
        n_reference_points=queries.n_reference_points,
        scale=scale,
        thresholds=th,
        n_false_candidates=int(false_cand.sum()),
        n_false=int(false_hit.sum()),
        n_phantom_candidates=int(phantom_cand.sum()),
        n_phantom=int(phantom_hit.sum()),
        n_missed_candidates=int(missed_cand.sum()),
        n_missed=int(missed_hit.sum()),
        worst_under_read=float(d_all[under] - f_all[under]),
        worst_under_read_at=tuple(float(v) for v in world(q_all[under])),  # pyright: ignore[reportArgumentType]  (world() gives (3,) coordinates)
        worst_under_read_d=float(d_all[under]),
        worst_over_read=float(f_all[over] - d_all[over]),
        worst_over_read_at=tuple(float(v) for v in world(q_all[over])),  # pyright: ignore[reportArgumentType]  (world() gives (3,) coordinates)
        worst_over_read_d=float(d_all[over]),
        box_mean_abs_error=float(np.mean(np.abs(f_box - d_box))),
        near_mean_abs_error=float(np.mean(np.abs(f_near - d_near))),
        false_points=world(box[false_hit][: th.max_marks]).astype(np.float32),
        missed_points=world(near[missed_hit][: th.max_marks]).astype(np.float32),
    )


def udf_safety(
    udf,
    points: np.ndarray,
    *,
    true_distance: Callable[[np.ndarray], np.ndarray] | None = None,
    thresholds: SafetyThresholds | None = None,
) -> SafetyReport:
    """The safety report of a ``UDF`` against ``points`` (N, 3), user units: the FULL cloud
    the fit was given (non-finite rows are dropped), or, with ``true_distance`` (world points
    (M, 3) -> world distances (M,)), against that exact geometry with queries drawn around
    ``points``."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    center, scale = np.asarray(udf.center, np.float64), float(udf.scale)
    return field_safety(
        udf.normalized,
        (pts - center) / scale,
        center=center,
        scale=scale,
        true_distance=true_distance,
        thresholds=thresholds,
    )


def safety_summary(report: SafetyReport) -> str:
    """One paragraph for ``vger fit`` to print."""
    th = report.thresholds
    against = (
        f"the full cloud ({report.n_reference_points} points)" if report.truth == "cloud" else "the exact geometry"
    )
    verdict = (
        "meets the targets" if report.meets() else "MISSES the targets (<= 0.1 % false, no phantom, <= 0.1 % missed)"
    )
    fmt = lambda p: "(" + ", ".join(f"{v:.3f}" for v in p) + ")"
    return (
        f"field safety against {against}, normalised units: false obstacles {100 * report.false_obstacle_rate:.2f} % "
        f"of {report.n_false_candidates} box queries with d >= {th.false_min_distance} read f < {th.false_ratio}·d; "
        f"{report.n_phantom} phantoms (d >= {th.phantom_min_distance}, f < {th.phantom_max_value}); missed obstacles "
        f"{100 * report.missed_obstacle_rate:.2f} % of {report.n_missed_candidates} near-surface queries with "
        f"d <= {th.missed_max_distance} read f > d + {th.missed_margin}; worst under-read {report.worst_under_read:.3f} "
        f"at {fmt(report.worst_under_read_at)} (d {report.worst_under_read_d:.3f}), worst over-read "
        f"{report.worst_over_read:.3f} at {fmt(report.worst_over_read_at)} (d {report.worst_over_read_d:.3f}): {verdict}."
    )


def safety_markers(report: SafetyReport) -> dict[str, np.ndarray]:
    """Points to mark in a figure, world coordinates: {"false": (K, 3), "missed": (M, 3)}."""
    return {"false": report.false_points, "missed": report.missed_points}
