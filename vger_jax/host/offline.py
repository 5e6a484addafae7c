"""Offline, synthetic backends: the host-side interface served by a known scene.

They stand in for the real models so the whole pipeline runs, and is measured, on a machine
with no GPU and no weights. Everything they return is labelled ``synthetic=True`` with a
``source`` that says "(synthetic)"; none of it is a result of Seva, DUSt3R, VGGT or
DepthAnything-V2.

* ``RenderedVideo`` (a ``VideoGenerator``): renders the scene along the requested camera path.
  It is an oracle video generator: every frame is geometrically exact.
* ``DepthFusion`` (a ``Reconstructor``): unprojects rendered depth with the known cameras, i.e.
  an oracle multi-view reconstructor, with optional depth noise and a per-point confidence
  that mimics where learned reconstructors are unsure (grazing angles, depth edges).
* ``SingleViewDepth`` (a ``Reconstructor``): the monocular baseline, from the input view only,
  with the error model documented on the class.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage

from vger_jax.host.interface import (
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_SYNTHETIC,
    Cameras,
    Reconstruction,
    Video,
)


def render_views(scene, cameras: Cameras):
    """Depth, normals and RGB of ``scene`` (a ``vger_jax.scenes.Scene``: anything with
    ``render(cameras)``) from every camera. The scene renders itself, so the host side needs
    no import of the scenes (which build on the host's cameras)."""
    return scene.render(cameras)


def _check_image(image: np.ndarray, cameras: Cameras) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] != 3 or image.dtype != np.uint8:
        raise ValueError(f"the input image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    if image.shape[:2] != (cameras.height, cameras.width):
        raise ValueError(
            f"the input image is {image.shape[1]}x{image.shape[0]} but the trajectory's cameras are "
            f"{cameras.width}x{cameras.height}"
        )
    return image


def require_cameras(video: Video, who: str) -> Cameras:
    """The video's cameras; ValueError naming reconstructor ``who`` when it has none."""
    if video.cameras is None:
        raise ValueError(
            f"{who} is a synthetic reconstructor that renders the known scene at the video's cameras; "
            "this video has no cameras (use a real reconstructor for frames without poses)"
        )
    return video.cameras


def empty_view_error(scene, cameras: Cameras, views: str) -> ValueError:
    """The error for ``views`` (e.g. "the input view") of ``cameras`` that see none of ``scene``."""
    eyes = np.round(cameras.centers, 3).tolist()
    return ValueError(
        f"the camera{'s' if len(cameras) > 1 else ''} at {eyes} see{'' if len(cameras) > 1 else 's'} nothing "
        f"of scene {scene.name!r} ({views} rendered empty depth): point the camera at the scene "
        f"(its look-at point is {scene.look_at.tolist()})"
    )


@dataclasses.dataclass(frozen=True)
class RenderedVideo:
    """A ``VideoGenerator`` that renders ``scene`` along the requested path (synthetic).

    Frame 0 is the given input image (a generator conditions on it and returns it as the
    first frame, as Seva does); frames 1.. are renders at the trajectory's cameras. The
    scene, not the image, is what the "generator" knows: pass the render of the input view
    (``scene.input_camera``) as the image for a consistent video. Deterministic, so ``seed``
    has no effect.
    """

    scene: Any  # a vger_jax.scenes.Scene (host does not import scenes)

    def generate(self, image: np.ndarray, trajectory: Cameras, seed: int = 0) -> Video:
        image = _check_image(image, trajectory)
        views = render_views(self.scene, trajectory)
        frames = np.array(views.rgb)
        frames[0] = image
        return Video(
            frames=frames,
            cameras=trajectory,
            synthetic=True,
            source=f"rendered (synthetic): scene {self.scene.name}",
        )


def _unproject(views, index: int, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    origins, dirs = views.cameras.pixel_rays(index)
    return origins[mask] + depth[mask][:, None] * dirs[mask]


def depth_edges(depth: np.ndarray, valid: np.ndarray, relative_jump: float) -> np.ndarray:
    """(H, W) bool: pixels at a depth discontinuity, i.e. whose 4-neighbour is invalid or
    differs in depth by more than ``relative_jump`` times the pixel's depth."""
    h, w = depth.shape
    edge = np.zeros((h, w), bool)
    for axis in (0, 1):
        for shift in (1, -1):
            nb_depth = np.roll(depth, shift, axis=axis)
            nb_valid = np.roll(valid, shift, axis=axis)
            jump = ~nb_valid | (np.abs(nb_depth - depth) > relative_jump * depth)
            # np.roll wraps around; a pixel on the image border has no neighbour there.
            border = [slice(None)] * 2
            border[axis] = slice(0, 1) if shift == 1 else slice(-1, None)
            jump[tuple(border)] = False
            edge |= jump
    return edge & valid


@dataclasses.dataclass(frozen=True)
class DepthFusion:
    """A ``Reconstructor`` that fuses exact rendered depth from the video's known cameras.

    For every frame it renders the scene's depth at ``video.cameras``, optionally adds
    i.i.d. Gaussian noise of ``depth_noise_std`` metres per pixel along the optical axis
    (seeded by ``seed``), and unprojects every valid pixel. Colours are the video's pixels.

    Confidence (kind "synthetic-geometric", in [0, 1]) is |cos| of the angle between the
    viewing ray and the surface normal, times ``edge_confidence`` at depth-discontinuity
    pixels (4-neighbour depth jump > ``edge_relative_jump`` x depth, or a neighbour that
    sees nothing) — where learned reconstructors are least sure. The default filter
    (threshold 0.2) drops rays more than ~78 degrees from the normal and edge pixels.

    Raises ValueError when no frame sees any of the scene.
    """

    scene: Any  # a vger_jax.scenes.Scene (host does not import scenes)
    depth_noise_std: float = 0.0
    seed: int = 0
    edge_relative_jump: float = 0.05
    edge_confidence: float = 0.1

    def reconstruct(self, video: Video) -> Reconstruction:
        cameras = require_cameras(video, "DepthFusion")
        views = render_views(self.scene, cameras)
        if not views.valid.any():
            raise empty_view_error(self.scene, cameras, f"all {len(cameras)} views")
        rng = np.random.default_rng(self.seed)
        points, colors, confidence, frame_index = [], [], [], []
        for i in range(len(cameras)):
            mask = views.valid[i]
            depth = views.depth[i].astype(np.float64)
            if self.depth_noise_std > 0:
                depth = depth + rng.normal(0.0, self.depth_noise_std, depth.shape)
                # Noise cannot move a point behind the camera.
                mask = mask & (depth > 1e-3)
            if not mask.any():
                continue
            _, dirs = cameras.pixel_rays(i)
            unit = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
            cos = np.abs(np.sum(unit * views.normals[i], axis=-1))
            edge = depth_edges(views.depth[i], views.valid[i], self.edge_relative_jump)
            conf = cos * np.where(edge, self.edge_confidence, 1.0)
            points.append(_unproject(views, i, depth, mask))
            colors.append(video.frames[i][mask])
            confidence.append(conf[mask])
            frame_index.append(np.full(int(mask.sum()), i, np.int32))
        noise = f", depth noise {self.depth_noise_std:g} m" if self.depth_noise_std > 0 else ""
        return Reconstruction(
            points=np.concatenate(points).astype(np.float32),
            colors=np.concatenate(colors),
            confidence=np.concatenate(confidence).astype(np.float32),
            confidence_kind=CONFIDENCE_KIND_SYNTHETIC,
            frame_index=np.concatenate(frame_index),
            cameras=cameras,
            synthetic=True,
            source=f"depth fusion of rendered depth, known cameras, {len(cameras)} frames{noise} (synthetic)",
        )


@dataclasses.dataclass(frozen=True)
class SingleViewDepth:
    """The monocular baseline (a ``Reconstructor``): depth from the input view alone.

    Error model, applied to the exact z-depth D of the input view (frame 0, at
    ``video.cameras[0]``; sky pixels, which monocular methods mask, stay empty):

    1. Boundary smearing. Monocular networks regress smooth disparity, so depth is blurred
       across object boundaries. The disparity 1/D is blurred with a Gaussian of standard
       deviation ``blur_sigma`` x image width (pixels), normalised over the valid pixels.
       Blurring *disparity* keeps planar regions exact (1/D is affine in the pixel
       coordinates on a plane), so the error concentrates at depth discontinuities: there a
       pixel's depth lands between the foreground's and the background's, and its point sits
       on the pixel's ray in free space in front of the background (or behind the foreground
       edge) — the "frustum-shaped tails" of the paper's Fig. 1.
    2. Global affine error: D' = depth_scale * D_blurred + depth_shift (metres); 1 and 0 by
       default, i.e. the scale-and-shift alignment of a relative model is assumed perfect.
    3. Optional i.i.d. Gaussian depth noise of ``depth_noise_std`` metres (seeded).

    One view sees no surface behind an object, so nothing behind objects is reconstructed.
    ``blur_sigma = 0`` (``SingleViewDepth.exact``) gives the exact single-view depth: only
    the missing occluded geometry separates it from the truth.

    Points carry no confidence (kind "none"). Raises ValueError when the input view sees
    nothing of the scene.
    """

    scene: Any  # a vger_jax.scenes.Scene (host does not import scenes)
    blur_sigma: float = 0.01
    depth_scale: float = 1.0
    depth_shift: float = 0.0
    depth_noise_std: float = 0.0
    seed: int = 0

    @classmethod
    def exact(cls, scene) -> SingleViewDepth:
        """Exact depth of the input view: the single-view upper bound."""
        return cls(scene, blur_sigma=0.0)

    def __post_init__(self):
        if self.blur_sigma < 0 or self.depth_scale <= 0 or self.depth_noise_std < 0:
            raise ValueError(
                f"SingleViewDepth: need blur_sigma >= 0, depth_scale > 0, depth_noise_std >= 0 "
                f"(got {self.blur_sigma}, {self.depth_scale}, {self.depth_noise_std})"
            )

    def estimate_depth(self, cameras: Cameras) -> tuple[np.ndarray, np.ndarray, object]:
        """The error model on view 0 of ``cameras``: (estimated depth (H, W) metres, valid
        mask (H, W), the exact rendering)."""
        views = render_views(self.scene, cameras[0])
        valid = views.valid[0]
        if not valid.any():
            raise empty_view_error(self.scene, cameras[0], "the input view")
        depth = views.depth[0].astype(np.float64)
        if self.blur_sigma > 0:
            sigma_px = self.blur_sigma * cameras.width
            disparity = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0)
            weight = ndimage.gaussian_filter(valid.astype(np.float64), sigma_px, mode="nearest")
            smeared = ndimage.gaussian_filter(disparity, sigma_px, mode="nearest")
            # weight > 0 wherever valid (the pixel itself contributes); guard the division anyway.
            disparity = np.where(valid, smeared / np.maximum(weight, 1e-12), 0.0)
            depth = np.where(valid, 1.0 / np.maximum(disparity, 1e-12), 0.0)
        depth = self.depth_scale * depth + self.depth_shift
        if self.depth_noise_std > 0:
            depth = depth + np.random.default_rng(self.seed).normal(0.0, self.depth_noise_std, depth.shape)
        valid = valid & (depth > 1e-3)
        return depth, valid, views

    def reconstruct(self, video: Video) -> Reconstruction:
        cameras = require_cameras(video, "SingleViewDepth")
        depth, valid, views = self.estimate_depth(cameras)
        points = _unproject(views, 0, depth, valid)
        model = "exact depth" if self.blur_sigma == 0 else f"boundary blur {self.blur_sigma:g} x width"
        if self.depth_scale != 1.0 or self.depth_shift != 0.0:
            model += f", depth x{self.depth_scale:g} + {self.depth_shift:g} m"
        if self.depth_noise_std > 0:
            model += f", noise {self.depth_noise_std:g} m"
        return Reconstruction(
            points=points.astype(np.float32),
            colors=video.frames[0][valid],
            confidence=None,
            confidence_kind=CONFIDENCE_KIND_NONE,
            frame_index=np.zeros(len(points), np.int32),
            cameras=cameras[0],
            synthetic=True,
            source=f"single-view depth of the input view ({model}) (synthetic)",
        )
