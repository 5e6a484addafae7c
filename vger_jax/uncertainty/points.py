"""Per-point uncertainty u_i in [0, 1], and how it travels with its points.

Two sources, both known to any pipeline that has a ``Reconstruction`` (no scene needed):

* the model's own confidence, mapped to an uncertainty by its ``confidence_kind``
  (``confidence_uncertainty``): "synthetic-geometric" (in [0, 1]) gives 1 - c; DUSt3R's and
  VGGT's 1 + exp(x) >= 1 give 1 / c = sigmoid(-x) (1 at the least confident end, -> 0 as the
  model grows sure); "none" carries no information and gives 0;
* how far the view the point was unprojected from is from the input view
  (``frame_uncertainty``): the angle between that frame's optical axis and the input
  frame's, over ``full_angle_deg`` (90 degrees: a view at right angles to the input, or
  beyond, is fully uncertain), clipped to [0, 1]. The paper's Sec. 5 observation is that
  generated geometry is reliable inside the input frustum and hallucinated outside it;
  the optical-axis angle is the simplest measure of "outside" that needs no scene centre.
  ``frame_measure="index"`` uses |frame index| / (number of frames - 1) instead, for
  reconstructions without cameras (wrong for closed orbits, whose last frame is near the
  first).

They are combined as a noisy-or, u = 1 - (1 - a u_conf)(1 - b u_frame) with weights a =
``confidence_weight`` and b = ``frame_weight`` in [0, 1]: either source alone can make a
point uncertain, and u = 0 only where both say the point is sure.

Carrying u through preprocessing: ``Reconstruction.select`` (and so ``filter_by_confidence``)
keeps every per-point array aligned; the UDF stage's ``prepare_cloud`` keeps a
``PointCloud``'s ``confidence`` aligned through normalisation and subsampling. So
``prepare_uncertain_cloud`` hands u to ``prepare_cloud`` as the confidence 1 - u (larger =
more trusted, the field's meaning) and reads it back. With no confidence filter in the UDF
config, ``prepare_cloud``'s choice of points depends only on the points, |P|, the method and
the seed, so the subsample is exactly the one ``fit_udf`` trains on
(``training_point_uncertainty`` checks this against a ``FitResult``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vger_jax import layout
from vger_jax.cloud import PointCloud, Similarity, prepare_cloud
from vger_jax.cloud.types import (
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_SYNTHETIC,
    CONFIDENCE_KIND_VGGT,
)
from vger_jax.storage import atomic_save_npz

# The reconstruction types are the host side's (``vger_jax.host.interface``); this stage reads
# only their arrays: ``Cameras`` for its ``forward`` (N, 3) axes, ``Reconstruction`` for
# ``confidence``, ``confidence_kind``, ``frame_index`` and ``cameras``.
Cameras = Any
Reconstruction = Any

POINT_UNCERTAINTY_FILE = layout.POINT_UNCERTAINTY_FILE
# Agreement (world units) between a FitResult's training points and the subsample this module
# draws: both are the same float32 points through the same float64 similarity.
TRAINING_POINTS_TOLERANCE = 1e-5


@dataclasses.dataclass(frozen=True)
class UncertaintyConfig:
    """How per-point uncertainty is formed and turned into a field. radius = 0: the paper."""

    confidence_weight: float = 0.5  # a: weight of the model-confidence term in the noisy-or
    frame_weight: float = 1.0  # b: weight of the view-distance term in the noisy-or
    full_angle_deg: float = 90.0  # optical-axis angle from the input view at which u_frame = 1
    frame_measure: Literal["angle", "index"] = "angle"  # view distance: optical-axis angle or frame index
    bandwidth: float = 0.1  # Gaussian kernel width of the field u(x), normalised units ([-1, 1] scene)
    radius: float = 0.0  # r in f_eff = f - r u(x), normalised units; 0 = the paper's policy

    def __post_init__(self):
        errors = []
        for name in ("confidence_weight", "frame_weight"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                errors.append(f"{name} must be in [0, 1] (got {v})")
        if not 0.0 < self.full_angle_deg <= 180.0:
            errors.append(f"full_angle_deg must be in (0, 180] (got {self.full_angle_deg})")
        if self.frame_measure not in ("angle", "index"):
            errors.append(f"frame_measure must be 'angle' or 'index' (got {self.frame_measure!r})")
        if not (np.isfinite(self.bandwidth) and self.bandwidth > 0):
            errors.append(f"bandwidth must be finite and > 0 (got {self.bandwidth})")
        if not (np.isfinite(self.radius) and self.radius >= 0):
            errors.append(f"radius must be finite and >= 0 (got {self.radius})")
        if errors:
            raise ValueError("invalid UncertaintyConfig: " + "; ".join(errors))

    def replace(self, **changes) -> UncertaintyConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def confidence_uncertainty(confidence: np.ndarray, kind: str) -> np.ndarray:
    """(M,) float32 in [0, 1]: the model's confidence (M,) of ``kind`` as an uncertainty."""
    c = np.asarray(confidence, np.float64)
    if kind == CONFIDENCE_KIND_SYNTHETIC:
        u = 1.0 - np.clip(c, 0.0, 1.0)
    elif kind in (CONFIDENCE_KIND_DUST3R, CONFIDENCE_KIND_VGGT):
        # c = 1 + exp(x) >= 1, so 1 / c = sigmoid(-x); values below 1 (not produced by these
        # models) are treated as the least confident.
        u = 1.0 / np.maximum(c, 1.0)
    elif kind == CONFIDENCE_KIND_NONE:
        u = np.zeros_like(c)
    else:
        known = [CONFIDENCE_KIND_NONE, CONFIDENCE_KIND_SYNTHETIC, CONFIDENCE_KIND_DUST3R, CONFIDENCE_KIND_VGGT]
        raise ValueError(f"no uncertainty mapping for confidence kind {kind!r}; known kinds: {known}")
    return np.where(np.isfinite(u), u, 1.0).astype(np.float32)


def view_angles(cameras: Cameras, reference: int = 0) -> np.ndarray:
    """(N,) float64 degrees: the angle between each camera's optical axis and camera
    ``reference``'s (the input view, frame 0)."""
    forward = cameras.forward
    cos = np.clip(forward @ forward[reference], -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def frame_uncertainty(
    frame_index: np.ndarray,
    cameras: Cameras | None,
    *,
    full_angle_deg: float = 90.0,
    measure: str = "angle",
    n_frames: int | None = None,
) -> np.ndarray:
    """(M,) float32 in [0, 1]: how far each point's frame (``frame_index`` (M,)) is from the
    input view (frame 0).

    measure "angle": optical-axis angle / ``full_angle_deg``, clipped (needs ``cameras``);
    "index": frame index / (``n_frames`` - 1), ``n_frames`` defaulting to the cameras' count
    or max(frame_index) + 1.
    """
    frame_index = np.asarray(frame_index, np.int64)
    if measure == "angle":
        if cameras is None:
            raise ValueError(
                "frame_uncertainty: the 'angle' measure needs the reconstruction's cameras and this one has none; "
                "use frame_measure='index' or frame_weight=0"
            )
        per_frame = np.clip(view_angles(cameras) / full_angle_deg, 0.0, 1.0)
        return per_frame[frame_index].astype(np.float32)
    if measure == "index":
        if n_frames is None:
            n_frames = len(cameras) if cameras is not None else int(frame_index.max(initial=0)) + 1
        if n_frames <= 1:
            return np.zeros(len(frame_index), np.float32)
        return np.clip(frame_index / (n_frames - 1), 0.0, 1.0).astype(np.float32)
    raise ValueError(f"frame_uncertainty: unknown measure {measure!r} (angle or index)")


def combine_uncertainty(
    u_conf: np.ndarray, u_frame: np.ndarray, confidence_weight: float, frame_weight: float
) -> np.ndarray:
    """Noisy-or: 1 - (1 - a u_conf)(1 - b u_frame), float32 in [0, 1]."""
    u = 1.0 - (1.0 - confidence_weight * np.asarray(u_conf, np.float64)) * (
        1.0 - frame_weight * np.asarray(u_frame, np.float64)
    )
    return np.clip(u, 0.0, 1.0).astype(np.float32)


def point_uncertainty(recon: Reconstruction, config: UncertaintyConfig | None = None) -> np.ndarray:
    """(M,) float32 in [0, 1]: the uncertainty of each point of ``recon`` (module docstring)."""
    config = config or UncertaintyConfig()
    u_conf = confidence_uncertainty(recon.confidence, recon.confidence_kind)
    if config.frame_weight == 0.0:
        u_frame = np.zeros(len(recon), np.float32)
    else:
        u_frame = frame_uncertainty(
            recon.frame_index, recon.cameras, full_angle_deg=config.full_angle_deg, measure=config.frame_measure
        )
    return combine_uncertainty(u_conf, u_frame, config.confidence_weight, config.frame_weight)


def _check_u(points: np.ndarray, u: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points, np.float32)
    u = np.asarray(u, np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{where}: points must have shape (M, 3), got {points.shape}")
    if u.shape != (len(points),):
        raise ValueError(f"{where}: need one uncertainty per point, shape ({len(points)},), got {u.shape}")
    if not np.all(np.isfinite(u)) or (u.size and (u.min() < 0.0 or u.max() > 1.0)):
        raise ValueError(
            f"{where}: uncertainties must be finite and in [0, 1] "
            f"(got [{np.nanmin(u) if u.size else 0:.4g}, {np.nanmax(u) if u.size else 0:.4g}])"
        )
    return points, u


def prepare_uncertain_cloud(
    points: np.ndarray,
    u: np.ndarray,
    *,
    n_points: int,
    method: Literal["uniform", "farthest"] = "uniform",
    seed: int = 0,
    source: str | None = None,
) -> tuple[np.ndarray, np.ndarray, Similarity, dict]:
    """``vger_jax.cloud.prepare_cloud`` (no confidence filter) with u carried along.

    points (M, 3) user units, u (M,) in [0, 1]. Returns (points (N, 3) in the cloud's own
    [-1, 1] frame, u (N,), the Similarity user -> that frame, prepare_cloud's report), N =
    min(n_points, points left after dropping non-finite ones).
    """
    points, u = _check_u(points, u, source or "prepare_uncertain_cloud")
    cloud = PointCloud(points=points, confidence=1.0 - u, source=source)
    prepared, similarity, report = prepare_cloud(cloud, n_points=n_points, method=method, seed=seed)
    u_out = np.clip(1.0 - prepared.confidence.astype(np.float64), 0.0, 1.0).astype(np.float32)  # pyright: ignore[reportOptionalMemberAccess]  (the cloud was built with a confidence)
    return np.asarray(prepared.points), u_out, similarity, report


def training_point_uncertainty(
    points: np.ndarray, u: np.ndarray, udf_config, fit_result=None
) -> tuple[np.ndarray, np.ndarray]:
    """The uncertainty of the |P| points a UDF is (or was) fitted to.

    points (M, 3), u (M,): the cloud given to ``fit_udf(PointCloud(points), udf_config)``.
    Returns (training points (N, 3) user units, u (N,)). With ``fit_result`` (that fit's
    ``FitResult``) the points are checked against its ``training_points``.

    Raises ValueError when ``udf_config`` filters by confidence (filter the Reconstruction
    first with ``filter_by_confidence``, which keeps per-point arrays aligned) or when the
    fit's training points differ from the subsample drawn here.
    """
    if udf_config.confidence_threshold is not None or udf_config.confidence_percentile is not None:
        raise ValueError(
            "training_point_uncertainty: the UDF config filters by confidence, so its points cannot be matched "
            "to their uncertainties; filter the Reconstruction first (filter_by_confidence) and fit without a threshold"
        )
    pts_n, u_n, similarity, _ = prepare_uncertain_cloud(
        points, u, n_points=udf_config.n_points, method=udf_config.subsample, seed=udf_config.seed
    )
    world = similarity.to_world(pts_n).astype(np.float32)
    if fit_result is not None:
        train = np.asarray(fit_result.training_points, np.float32)
        if train.shape != world.shape or not np.allclose(train, world, rtol=0.0, atol=TRAINING_POINTS_TOLERANCE):
            raise ValueError(
                f"training_point_uncertainty: the fit's {len(train)} training points are not the {len(world)} points "
                "drawn from this cloud with its config (was it fitted to another cloud or config?)"
            )
    return world, u_n


def save_point_uncertainty(
    directory: str | Path,
    points: np.ndarray,
    u: np.ndarray,
    config: UncertaintyConfig | None = None,
    *,
    synthetic: bool,
    source: str = "",
) -> Path:
    """Writes ``point_uncertainty.npz`` (points (N, 3) user units, u (N,), the config and
    provenance) into ``directory`` atomically; a fit folder is the intended place."""
    points, u = _check_u(points, u, str(directory))
    meta = {"config": (config or UncertaintyConfig()).to_dict(), "synthetic": bool(synthetic), "source": str(source)}
    path = Path(directory) / POINT_UNCERTAINTY_FILE
    return atomic_save_npz(path, points=points, u=u, meta=np.asarray(json.dumps(meta)))


def load_point_uncertainty(directory: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Reads ``point_uncertainty.npz`` from ``directory``: (points (N, 3), u (N,), meta).
    Raises FileNotFoundError / ValueError naming the file."""
    path = Path(directory) / POINT_UNCERTAINTY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no per-point uncertainty here (write it with save_point_uncertainty)")
    try:
        with np.load(path, allow_pickle=False) as data:
            points, u, meta = data["points"], data["u"], json.loads(str(data["meta"]))
    except (KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path}: not a point-uncertainty file ({err})") from err
    points, u = _check_u(points, u, str(path))
    return points, u, meta
