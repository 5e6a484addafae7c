"""Sensor-like organised depth of the synthetic scenes: what a stereo or ToF camera returns.

synthetic: rendered from the analytic scenes, then degraded by a noise model; no real sensor.

Per view (``sensor_scan``): the exact z-depth of each pixel (``scenes.render.render_views``),
then, in this order, with one ``numpy`` generator seeded by ``SensorModel.seed`` and the view:

* flying pixels: at a depth edge (a 4-neighbour whose depth differs by more than
  ``edge_jump`` · z, or that sees nothing) a share ``flying_share`` of the edge pixels read a
  depth between the near and the far side, z = z_near + t (z_far − z_near), t ~ U(0, 1) (mixed
  returns of a ToF pixel, stereo matching windows straddling the edge); an edge next to
  nothing seen mixes with z + ``flying_max_offset``;
* edge dropouts: a share ``edge_dropout`` of the remaining edge pixels return nothing;
* random dropouts: a share ``dropout`` of all pixels return nothing;
* range-dependent noise: z += N(0, (``noise_at_1m`` · z^``noise_power``)²) (stereo: power 2);
* beyond ``max_range`` metres: nothing.

"Nothing" is NaN in the organised (H, W, 3) array, as an organised ROS/Open3D cloud has it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vger_jax.host.interface import Cameras
from vger_jax.scenes.render import render_views

SYNTHETIC_NOTE = "synthetic: rendered from an analytic scene with a sensor noise model (scenes/sensor.py)"


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """A depth sensor's error model (defaults: a consumer stereo camera at 0.5–3 m)."""

    noise_at_1m: float = 0.003  # m, depth noise std at 1 m
    noise_power: float = 2.0  # std grows as z^this (stereo: 2, ToF: ~1)
    dropout: float = 0.02  # share of pixels with no return, at random
    edge_jump: float = 0.05  # relative depth jump that makes a depth edge
    flying_share: float = 0.5  # share of edge pixels that read between the two sides
    flying_max_offset: float = 0.3  # m, the far side of an edge next to nothing seen
    edge_dropout: float = 0.3  # share of the other edge pixels with no return
    max_range: float = 4.0  # m, no return beyond
    seed: int = 0

    def __post_init__(self):
        errors = [
            f"{name} must be in [0, 1] (got {getattr(self, name)})"
            for name in ("dropout", "flying_share", "edge_dropout")
            if not 0.0 <= getattr(self, name) <= 1.0
        ]
        for name in ("noise_at_1m", "edge_jump", "flying_max_offset", "max_range"):
            if getattr(self, name) < 0:
                errors.append(f"{name} must be >= 0 (got {getattr(self, name)})")
        if errors:
            raise ValueError("invalid SensorModel: " + "; ".join(errors))

    @classmethod
    def exact(cls) -> SensorModel:
        """No error at all: the renderer's depth (for references)."""
        return cls(noise_at_1m=0.0, dropout=0.0, flying_share=0.0, edge_dropout=0.0, max_range=np.inf)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, eq=False)
class SensorScan:
    """One sensor-like view.

    Attributes:
      organised: (H, W, 3) float32 world points, NaN where there is no return.
      depth: (H, W) float32 z-depth, metres, NaN where there is no return.
      flying: (H, W) bool, pixels whose depth was moved between the two sides of an edge.
      camera: the view (one camera).
    """

    organised: np.ndarray
    depth: np.ndarray
    flying: np.ndarray
    camera: Cameras

    @property
    def points(self) -> np.ndarray:
        """(M, 3) float32: the finite points, row-major pixel order."""
        flat = self.organised.reshape(-1, 3)
        return flat[np.all(np.isfinite(flat), axis=1)]


def depth_edges(depth: np.ndarray, valid: np.ndarray, jump: float) -> tuple[np.ndarray, np.ndarray]:
    """(edge (H, W) bool, far (H, W) float depth of the farther 4-neighbour across the edge,
    +inf where that neighbour sees nothing) of valid pixels at a depth discontinuity."""
    z = np.where(valid, depth, np.inf)
    pad = np.pad(z, 1, mode="edge")  # a border pixel's missing neighbour is itself: no edge
    neighbours = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])  # (4, H, W)
    with np.errstate(invalid="ignore"):  # inf − inf between two pixels that see nothing
        farther = neighbours - z[None] > jump * z[None]
    edge = valid & np.any(farther, axis=0)
    far = np.where(farther, neighbours, -np.inf).max(axis=0)
    return edge, far


def degrade_depth(
    depth: np.ndarray, valid: np.ndarray, model: SensorModel, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Applies ``model`` to exact z-depth (H, W) with its valid mask: (depth with NaN, flying mask)."""
    z = np.where(valid, depth, np.nan).astype(np.float64)
    edge, far = depth_edges(depth, valid, model.edge_jump)
    u = rng.random(z.shape)
    flying = edge & (u < model.flying_share)
    far = np.where(np.isinf(far), z + model.flying_max_offset, far)
    t = rng.random(z.shape)
    z = np.where(flying, z + t * (far - z), z)
    z[edge & ~flying & (rng.random(z.shape) < model.edge_dropout)] = np.nan
    z[rng.random(z.shape) < model.dropout] = np.nan
    sigma = model.noise_at_1m * np.power(np.nan_to_num(z, nan=0.0), model.noise_power)
    z = z + sigma * rng.standard_normal(z.shape)
    z[~(z <= model.max_range) | ~(z > 0)] = np.nan
    return z.astype(np.float32), flying


def sensor_scans(scene, cameras: Cameras, model: SensorModel | None = None) -> list[SensorScan]:
    """Sensor-like scans of ``scene`` from every camera in ``cameras`` (one render call)."""
    model = model or SensorModel()
    views = render_views(scene, cameras)
    scans = []
    for i in range(len(cameras.K)):
        rng = np.random.default_rng([model.seed, i])
        depth, flying = degrade_depth(views.depth[i], views.valid[i], model, rng)
        origins, dirs = cameras.pixel_rays(i)
        organised = (origins + depth[..., None].astype(np.float64) * dirs).astype(np.float32)
        camera = Cameras(K=cameras.K[i], c2w=cameras.c2w[i], width=cameras.width, height=cameras.height)
        scans.append(SensorScan(organised=organised, depth=depth, flying=flying, camera=camera))
    return scans


def sensor_scan(scene, camera: Cameras, model: SensorModel | None = None) -> SensorScan:
    """A sensor-like scan of ``scene`` from one camera."""
    return sensor_scans(scene, camera, model)[0]


def sensor_cloud(
    scene, *, n_views: int = 1, width: int = 160, height: int = 120, model: SensorModel | None = None
) -> tuple[np.ndarray, list[SensorScan]]:
    """(points (M, 3) float32, scans): ``n_views`` sensor-like scans of ``scene`` along its
    video path (view 0 the input camera; ``n_views`` = 1: the input view alone), fused by
    concatenation, as a multi-view scan of a static scene is."""
    cameras = scene.video_cameras(n_views, width, height) if n_views > 1 else scene.input_camera(width, height)
    scans = sensor_scans(scene, cameras, model)
    return np.concatenate([s.points for s in scans]), scans
