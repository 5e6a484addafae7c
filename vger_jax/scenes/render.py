"""Headless CPU renderer: depth, normals and Lambertian RGB of a scene along a camera path.

Uses open3d's ``RaycastingScene`` (Embree) on the scene's mesh: one ray through each pixel
centre, first hit only. The output is a deterministic function of (scene, cameras): no
sampling, no anti-aliasing, a fixed directional light.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from vger_jax._env import import_open3d
from vger_jax.host.interface import Cameras

# Fixed light: a sun above, slightly in front of and to the left of the default input views.
LIGHT_DIRECTION = np.array([0.4, -0.6, 1.0]) / np.linalg.norm([0.4, -0.6, 1.0])
AMBIENT = 0.35  # fraction of a surface's colour lit by ambient light (back faces are not black)
BACKGROUND_RGB = (205, 220, 235)  # "sky" where a ray hits nothing


@dataclasses.dataclass(frozen=True, eq=False)
class RenderedViews:
    """What the renderer sees from each camera.

    Attributes:
      depth: (N, H, W) float32 z-depth in metres (distance along the optical axis), 0 where
        the ray hits nothing.
      valid: (N, H, W) bool, True where the ray hits the scene.
      normals: (N, H, W, 3) float32 unit surface normals in world coordinates, turned to
        face the camera; 0 where invalid.
      rgb: (N, H, W, 3) uint8 Lambertian shading of the parts' colours, background elsewhere.
      part_index: (N, H, W) int32 index into ``scene.parts`` of the surface hit, -1 for none.
      cameras: the cameras rendered.
    """

    depth: np.ndarray
    valid: np.ndarray
    normals: np.ndarray
    rgb: np.ndarray
    part_index: np.ndarray
    cameras: Cameras

    def points(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """World points of the valid pixels of view ``index``: (points (M, 3) float64,
        pixel mask (H, W) bool) with points in row-major pixel order."""
        origins, dirs = self.cameras.pixel_rays(index)
        mask = self.valid[index]
        pts = origins[mask] + self.depth[index][mask][:, None] * dirs[mask]
        return pts, mask


class SceneRenderer:
    """A scene's mesh loaded into an open3d raycasting scene, one geometry per part."""

    def __init__(self, scene):
        o3d = import_open3d()
        self.scene = scene
        self._raycaster = o3d.t.geometry.RaycastingScene()
        self._invalid_id = int(o3d.t.geometry.RaycastingScene.INVALID_ID)
        ids = []
        for part in scene.parts:
            mesh = o3d.t.geometry.TriangleMesh.from_legacy(part.mesh())
            ids.append(int(self._raycaster.add_triangles(mesh)))
        # geometry id -> part index (ids are 0, 1, ... in practice; the table makes it explicit)
        self._part_of_id = np.full(max(ids) + 2, -1, np.int32)
        self._part_of_id[np.asarray(ids)] = np.arange(len(ids), dtype=np.int32)
        self._colors = np.asarray([p.color for p in scene.parts], np.float64)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of rays (..., 3) + (..., 3) (directions need not be unit).

        Returns (t (...,) float64 with hit = origin + t * direction, inf where none;
        part index (...,) int32, -1 where none; face normals (..., 3) as stored in the mesh,
        outward).
        """
        o3d = import_open3d()
        shape = np.shape(origins)[:-1]
        rays = np.concatenate([np.reshape(origins, (-1, 3)), np.reshape(directions, (-1, 3))], axis=1)
        out = self._raycaster.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))  # pyright: ignore[reportCallIssue]  (open3d's stubs omit Tensor(ndarray))
        t = out["t_hit"].numpy().astype(np.float64)
        gid = out["geometry_ids"].numpy().astype(np.int64)
        normals = out["primitive_normals"].numpy().astype(np.float64)
        hit = np.isfinite(t) & (gid != self._invalid_id)
        part = np.full(gid.shape, -1, np.int32)
        part[hit] = self._part_of_id[gid[hit]]
        t[~hit] = np.inf
        normals[~hit] = 0.0
        return t.reshape(shape), part.reshape(shape), normals.reshape(shape + (3,))

    def render(self, cameras: Cameras) -> RenderedViews:
        """Renders every view of ``cameras``."""
        n, h, w = len(cameras), cameras.height, cameras.width
        depth = np.zeros((n, h, w), np.float32)
        valid = np.zeros((n, h, w), bool)
        normals = np.zeros((n, h, w, 3), np.float32)
        rgb = np.empty((n, h, w, 3), np.uint8)
        part_index = np.full((n, h, w), -1, np.int32)
        for i in range(n):
            origins, dirs = cameras.pixel_rays(i)
            t, part, nrm = self.cast(origins, dirs)
            hit = part >= 0
            facing = np.sum(nrm * dirs, axis=-1) > 0.0
            nrm = np.where(facing[..., None], -nrm, nrm)
            shade = AMBIENT + (1.0 - AMBIENT) * np.clip(nrm @ LIGHT_DIRECTION, 0.0, 1.0)
            color = self._colors[np.maximum(part, 0)] * shade[..., None]
            image = np.where(hit[..., None], np.round(255.0 * np.clip(color, 0.0, 1.0)), BACKGROUND_RGB)
            depth[i] = np.where(hit, t, 0.0)
            valid[i] = hit
            normals[i] = np.where(hit[..., None], nrm, 0.0)
            rgb[i] = image.astype(np.uint8)
            part_index[i] = part
        return RenderedViews(depth=depth, valid=valid, normals=normals, rgb=rgb, part_index=part_index, cameras=cameras)

    def visible_from(self, points: np.ndarray, eye: np.ndarray, tolerance: float = 2e-3) -> np.ndarray:
        """(M,) bool: whether each world point (M, 3) is seen from ``eye`` (3,), i.e. the
        segment eye -> point reaches the point's surface before hitting anything else
        (``tolerance`` metres of slack for points on a surface)."""
        points = np.asarray(points, np.float64)
        dirs = points - np.asarray(eye, np.float64)
        t, _, _ = self.cast(np.broadcast_to(eye, dirs.shape), dirs)
        length = np.linalg.norm(dirs, axis=1)
        return t * length >= length - tolerance


@functools.lru_cache(maxsize=16)
def scene_renderer(scene) -> SceneRenderer:
    """The (cached) renderer of ``scene``; building it tessellates and uploads the mesh."""
    return SceneRenderer(scene)


def render_views(scene, cameras: Cameras) -> RenderedViews:
    """Depth, normals and RGB of ``scene`` from every camera of ``cameras``."""
    return scene_renderer(scene).render(cameras)
