"""A controlled, seeded hallucination model for the offline fusion (SYNTHETIC).

The paper's Sec. 5 ("Limitations") reports that video models synthesise the geometry inside
the input camera's view well but hallucinate outside it, more so the farther the view moves.
``HallucinatingFusion`` is a ``Reconstructor`` that reproduces that on a known scene, so an
uncertainty-aware policy can be measured against the truth. It fuses the exact rendered depth
of every frame (as ``DepthFusion``; with severity 0 its output is ``DepthFusion``'s exactly)
and then corrupts the frames far from the input view:

* Each frame gets a weight h in [0, 1] from the angle between its optical axis and the input
  frame's: 0 up to ``onset_deg``, rising linearly to 1 at ``full_deg``. The input view
  (frame 0) is never corrupted. A point from frame i is corrupted with strength
  s = severity x h_i.
* ``missing``: a point is dropped where Phi(n(p)) < ``max_missing`` x s, n a smooth seeded
  random field (random Fourier features, correlation length ``length_scale``, marginal close
  to N(0, 1)), so whole patches of the far side vanish, the same patches in every far frame.
* ``displaced``: a point moves by exactly ``max_shift`` x s metres in the direction of a
  smooth seeded random unit vector field v(p) (correlation length ``shift_length_scale``,
  object-sized, so surfaces are moved and warped rather than torn): the far side is
  reconstructed in the wrong place, consistently across frames, smoothly in space.
* ``phantom``: ceil(severity x ``max_phantoms``) seeded spheres of radius ``phantom_radius``
  that do not exist are placed in free space the input view cannot see (occluded in the input
  view or outside its frustum, behind the look-at point as seen from the input camera, away
  from the scene's starts and goals) and a corrupted frame can (its centre in that frame's
  image); every frame with s > 0 renders them (ray-sphere
  intersection per pixel, occluded by and occluding the true geometry).
* ``all``: the three at once.

Every point of a corrupted frame has its confidence multiplied by 1 - ``confidence_drop`` x s
(the reconstructor is less sure far from the input; hallucinated points carry this lower
confidence too, which the default filter at 0.2 may drop). Points keep their ``frame_index``.

Deterministic: the output is a function of (scene, video, parameters, seed). Everything it
returns is labelled synthetic; it models no particular video model.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy.special import ndtr

from vger_jax.host.interface import CONFIDENCE_KIND_SYNTHETIC, Reconstruction, Video
from vger_jax.host.offline import depth_edges, empty_view_error, render_views, require_cameras
from vger_jax.uncertainty.points import view_angles

HALLUCINATION_MODES = ("missing", "displaced", "phantom", "all")
# The table's severity sweep.
SEVERITIES = {"none": 0.0, "mild": 0.5, "severe": 1.0}
# Random Fourier features per noise field: enough for a near-Gaussian marginal.
_N_FEATURES = 64
# Phantom placement: clearance from the true solid and from starts/goals, metres.
_PHANTOM_CLEARANCE = 0.05
_PHANTOM_TASK_CLEARANCE = 0.1
_PHANTOM_TRIES = 4000
_PHANTOM_COLOR = np.array([150, 150, 150], np.uint8)


@dataclasses.dataclass(frozen=True)
class _NoiseField:
    """n(p) = sqrt(2/M) sum_m cos(omega_m . p + phi_m): smooth, marginal close to N(0, 1)."""

    omega: np.ndarray  # (M, 3) 1 / metres
    phase: np.ndarray  # (M,)

    @classmethod
    def draw(cls, rng: np.random.Generator, length_scale: float) -> _NoiseField:
        return cls(rng.normal(0.0, 1.0 / length_scale, (_N_FEATURES, 3)), rng.uniform(0.0, 2.0 * np.pi, _N_FEATURES))

    def __call__(self, p: np.ndarray) -> np.ndarray:
        return np.sqrt(2.0 / len(self.phase)) * np.cos(np.asarray(p, np.float64) @ self.omega.T + self.phase).sum(-1)


@dataclasses.dataclass(frozen=True)
class HallucinatingFusion:
    """Depth fusion with a seeded hallucination model far from the input view (module
    docstring). A ``Reconstructor``; needs ``video.cameras``, frame 0 the input view.

    scene: the ``vger_jax.scenes.Scene`` the video was rendered from; mode: one of
    ``HALLUCINATION_MODES``; severity in [0, 1] (0: exact fusion); seed: the hallucination's
    randomness. Lengths in metres, angles in degrees.
    """

    scene: Any  # a vger_jax.scenes.Scene (host does not import scenes)
    mode: str = "displaced"
    severity: float = 1.0
    seed: int = 0
    onset_deg: float = 30.0  # frames within this optical-axis angle of the input view are exact
    full_deg: float = 90.0  # frames at or beyond this angle hallucinate at full strength
    length_scale: float = 0.15  # correlation length of the missing patches, m
    shift_length_scale: float = 0.5  # correlation length of the displacement field (object-sized warps), m
    max_missing: float = 0.8  # fraction of a fully hallucinating frame's surface that is dropped
    max_shift: float = 0.1  # displacement of fully hallucinated geometry, m
    max_phantoms: int = 3  # phantom spheres at severity 1
    phantom_radius: float = 0.1  # m
    confidence_drop: float = 0.5  # confidence x (1 - confidence_drop x s)
    edge_relative_jump: float = 0.05  # as DepthFusion
    edge_confidence: float = 0.1  # as DepthFusion

    def __post_init__(self):
        errors = []
        if self.mode not in HALLUCINATION_MODES:
            errors.append(f"mode must be one of {HALLUCINATION_MODES} (got {self.mode!r})")
        if not 0.0 <= self.severity <= 1.0:
            errors.append(f"severity must be in [0, 1] (got {self.severity})")
        if not 0.0 <= self.onset_deg < self.full_deg <= 180.0:
            errors.append(f"need 0 <= onset_deg < full_deg <= 180 (got {self.onset_deg}, {self.full_deg})")
        for name in ("length_scale", "shift_length_scale", "phantom_radius"):
            if not getattr(self, name) > 0:
                errors.append(f"{name} must be > 0 (got {getattr(self, name)})")
        for name in ("max_missing", "confidence_drop"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                errors.append(f"{name} must be in [0, 1] (got {getattr(self, name)})")
        if self.max_shift < 0 or self.max_phantoms < 0:
            errors.append(f"max_shift and max_phantoms must be >= 0 (got {self.max_shift}, {self.max_phantoms})")
        if errors:
            raise ValueError("invalid HallucinatingFusion: " + "; ".join(errors))

    # ------------------------------------------------------------------ the model's parts
    def frame_strength(self, cameras) -> np.ndarray:
        """(N,) s_i = severity x h_i for the N cameras (camera 0 the input view)."""
        angles = view_angles(cameras)
        h = np.clip((angles - self.onset_deg) / (self.full_deg - self.onset_deg), 0.0, 1.0)
        h[0] = 0.0
        return self.severity * h

    def _uses(self, mode: str) -> bool:
        return self.mode in (mode, "all") and self.severity > 0.0

    def _draw(self):
        # One fixed order of draws, whatever the mode: a seed means the same patches,
        # displacement field and phantom candidates in every mode.
        rng = np.random.default_rng(self.seed)
        missing = _NoiseField.draw(rng, self.length_scale)
        shift = [_NoiseField.draw(rng, self.shift_length_scale) for _ in range(3)]
        return rng, missing, shift

    def phantom_centers(self, cameras, input_depth: np.ndarray, input_valid: np.ndarray) -> np.ndarray:
        """(P, 3) metres: the phantom spheres' centres (P = ceil(severity x max_phantoms), or
        fewer when free space that the input cannot see and a corrupted frame can has no room
        for them). cameras: the video's (camera 0 the input view); input_depth, input_valid:
        the input view's rendered z-depth and mask (H, W)."""
        count = int(math.ceil(self.severity * self.max_phantoms - 1e-9)) if self._uses("phantom") else 0
        corrupted = np.nonzero(self.frame_strength(cameras) > 0)[0]
        if count == 0 or len(corrupted) == 0:
            return np.zeros((0, 3))
        input_camera = cameras[0]
        rng, _, _ = self._draw()
        scene, r = self.scene, self.phantom_radius
        lo = np.asarray(scene.bounds_min, np.float64) + r
        hi = np.asarray(scene.bounds_max, np.float64) - r
        lo[2] = max(lo[2], r + _PHANTOM_CLEARANCE)
        candidates = rng.uniform(lo, hi, (_PHANTOM_TRIES, 3))
        clear = scene.signed_distance(candidates) > r + _PHANTOM_CLEARANCE
        tasks = np.concatenate([scene.starts, scene.goals])
        away = np.min(np.linalg.norm(candidates[:, None] - tasks[None], axis=-1), axis=1) > r + _PHANTOM_TASK_CLEARANCE
        view = np.asarray(scene.input_eye, np.float64) - np.asarray(scene.look_at, np.float64)
        offset = candidates - np.asarray(scene.look_at, np.float64)
        behind = offset[:, :2] @ view[:2] < 0.0
        # Unseen by the input view: behind the camera, outside the image, or behind the
        # input depth by more than the radius (occluded). A sky pixel is seen free space.
        uv, z = input_camera.project(candidates, 0)
        h, w = input_depth.shape
        px = np.floor(uv).astype(np.int64)
        inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        unseen = ~inside
        i_in = np.nonzero(inside)[0]
        pu, pv = px[i_in, 0], px[i_in, 1]
        occluded = input_valid[pv, pu] & (input_depth[pv, pu] < z[i_in] - r)
        unseen[i_in] = occluded
        # ... and in the image of at least one corrupted frame, so it is rendered somewhere.
        shown = np.zeros(len(candidates), bool)
        for j in corrupted:
            uv, z = cameras.project(candidates, int(j))
            shown |= (z > r) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        ok = np.nonzero(clear & away & behind & unseen & shown)[0]
        centers: list[np.ndarray] = []
        for i in ok:  # in draw order; phantoms do not overlap each other
            if all(np.linalg.norm(candidates[i] - c) > 2.0 * r for c in centers):
                centers.append(candidates[i])
            if len(centers) == count:
                break
        return np.asarray(centers, np.float64).reshape(-1, 3)

    # ------------------------------------------------------------------ Reconstructor
    def reconstruct(self, video: Video) -> Reconstruction:
        return self.reconstruct_with_report(video)[0]

    def reconstruct_with_report(self, video: Video) -> tuple[Reconstruction, dict]:
        """(the Reconstruction, what was corrupted: points "dropped", "displaced", phantom
        pixels added ("phantom"), "phantom_centers" (P, 3) metres, per-frame "strength" s_i)."""
        cameras = require_cameras(video, "HallucinatingFusion")
        views = render_views(self.scene, cameras)
        if not views.valid.any():
            raise empty_view_error(self.scene, cameras, f"all {len(cameras)} views")
        strength = self.frame_strength(cameras)
        _, missing_field, shift_fields = self._draw()
        centers = self.phantom_centers(cameras, np.asarray(views.depth[0], np.float64), np.asarray(views.valid[0]))
        points, colors, confidence, frame_index = [], [], [], []
        counts = {"dropped": 0, "displaced": 0, "phantom": 0}
        for i in range(len(cameras)):
            s = float(strength[i])
            origins, dirs = cameras.pixel_rays(i)
            depth = np.asarray(views.depth[i], np.float64)
            valid = np.array(views.valid[i])
            unit = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
            cos = np.abs(np.sum(unit * views.normals[i], axis=-1))
            edge = depth_edges(views.depth[i], views.valid[i], self.edge_relative_jump)
            conf = cos * np.where(edge, self.edge_confidence, 1.0)
            rgb = np.array(video.frames[i])
            phantom = np.zeros_like(valid)
            if s > 0 and len(centers):
                t, normal = _ray_spheres(origins, dirs, centers, self.phantom_radius)
                phantom = np.isfinite(t) & (~valid | (t < depth))
                depth = np.where(phantom, t, depth)
                conf = np.where(phantom, np.abs(np.sum(unit * normal, axis=-1)), conf)
                rgb[phantom] = _PHANTOM_COLOR
                valid = valid | phantom
                counts["phantom"] += int(phantom.sum())
            if not valid.any():
                continue
            pts = origins[valid] + depth[valid][:, None] * dirs[valid]
            c = conf[valid]
            keep = np.ones(len(pts), bool)
            if s > 0:
                real = ~phantom[valid]
                if self._uses("missing"):
                    drop = real & (ndtr(missing_field(pts)) < self.max_missing * s)
                    keep &= ~drop
                    counts["dropped"] += int(drop.sum())
                if self._uses("displaced") and self.max_shift > 0:
                    v = np.stack([f(pts) for f in shift_fields], axis=-1)
                    v /= np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
                    pts = np.where(real[:, None], pts + self.max_shift * s * v, pts)
                    counts["displaced"] += int((real & keep).sum())
                c = c * (1.0 - self.confidence_drop * s)
            points.append(pts[keep])
            colors.append(rgb[valid][keep])
            confidence.append(c[keep])
            frame_index.append(np.full(int(keep.sum()), i, np.int32))
        counts["phantom_centers"] = centers.tolist()
        counts["strength"] = strength.tolist()
        recon = Reconstruction(
            points=np.concatenate(points).astype(np.float32),
            colors=np.concatenate(colors),
            confidence=np.concatenate(confidence).astype(np.float32),
            confidence_kind=CONFIDENCE_KIND_SYNTHETIC,
            frame_index=np.concatenate(frame_index),
            cameras=cameras,
            synthetic=True,
            source=(
                f"depth fusion of rendered depth with a hallucination model (mode {self.mode}, severity "
                f"{self.severity:g}, seed {self.seed}), known cameras, {len(cameras)} frames (synthetic)"
            ),
        )
        return recon, counts


def _ray_spheres(origins: np.ndarray, dirs: np.ndarray, centers: np.ndarray, radius: float):
    """Nearest hit of rays o + t d (H, W, 3 each; t is z-depth since d_z = 1 in the camera
    frame) with the spheres (P, 3): (t (H, W), inf where nothing is hit; outward unit normal
    (H, W, 3) at the hit)."""
    a = np.sum(dirs * dirs, -1)
    best = np.full(a.shape, np.inf)
    normal = np.zeros(dirs.shape)
    for c in centers:
        oc = origins - c
        b = 2.0 * np.sum(dirs * oc, -1)
        cc = np.sum(oc * oc, -1) - radius * radius
        disc = b * b - 4.0 * a * cc
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2.0 * a)
        hit = (disc >= 0) & (t > 1e-6) & (t < best)
        best = np.where(hit, t, best)
        p = origins + t[..., None] * dirs
        normal = np.where(hit[..., None], (p - c) / radius, normal)
    return best, normal
