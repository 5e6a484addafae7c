"""A synthetic scene: coloured primitives with exact geometry, an input view and motion tasks.

World frame: metres, z up, the floor's top at z = 0. A scene knows

* its exact signed distance (a ``vger_jax.policy.fields.Union`` pytree, so the policy can run
  on the true geometry and ``jax.grad`` flows through it),
* its mesh for the renderer (the same primitives, finely tessellated),
* the input camera that takes "the one photo", the camera path its synthetic video follows,
* start/goal pairs that make a motion policy do something interesting,
* the "ground-truth" surface: points sampled uniformly by area on every surface a camera
  could see (see ``reference_points``), standing in for the paper's DUSt3R-on-all-photos.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.host.cameras import camera_path, look_at_camera
from vger_jax.host.interface import Cameras
from vger_jax.policy import fields
from vger_jax.scenes.primitives import MESH_TOLERANCE, Part
from vger_jax.scenes.render import render_views

# Offset along the outward normal used to decide whether a surface point is exposed (not a
# contact face or a face buried inside another primitive); well above MESH_TOLERANCE.
EXPOSED_PROBE = 2e-3
# Points of the field evaluated per jitted call (bounds memory, one compile per scene).
_FIELD_CHUNK = 65_536


@jax.jit
def _signed(field, x):
    return field.signed(x)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A synthetic scene (see the module docstring).

    Attributes:
      name: one of ``SCENE_NAMES``.
      description: one line on what is in it and what the motion tasks test.
      parts: the coloured primitives; the solid is their union.
      bounds_min, bounds_max: (3,) metres, the region of interest (every exposed surface
        that counts as ground truth lies inside it; the starts and goals too).
      look_at: (3,) metres, the point the input camera and its video look at.
      input_eye: (3,) metres, the input camera's centre.
      fov_deg: the input camera's field of view across the longer image side.
      video_preset: the camera path preset (``vger_jax.host.cameras.CAMERA_PRESETS``) the
        synthetic video follows by default.
      task_names: (P,) a name for each start/goal pair.
      starts, goals: (P, 3) metres, in free space.
    """

    name: str
    description: str
    parts: tuple[Part, ...]
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    look_at: np.ndarray
    input_eye: np.ndarray
    fov_deg: float
    video_preset: str
    task_names: tuple[str, ...]
    starts: np.ndarray
    goals: np.ndarray

    def __post_init__(self):
        for attr in ("bounds_min", "bounds_max", "look_at", "input_eye"):
            v = np.array(getattr(self, attr), np.float64)
            if v.shape != (3,):
                raise ValueError(f"Scene {self.name}: {attr} must have shape (3,), got {v.shape}")
            v.setflags(write=False)
            object.__setattr__(self, attr, v)
        starts = np.array(self.starts, np.float64).reshape(-1, 3)
        goals = np.array(self.goals, np.float64).reshape(-1, 3)
        if starts.shape != goals.shape or len(starts) != len(self.task_names):
            raise ValueError(
                f"Scene {self.name}: {len(self.task_names)} task names, {len(starts)} starts, {len(goals)} goals"
            )
        for arr in (starts, goals):
            arr.setflags(write=False)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "goals", goals)
        object.__setattr__(self, "parts", tuple(self.parts))
        object.__setattr__(self, "task_names", tuple(self.task_names))
        object.__setattr__(self, "_field", fields.union([p.shape for p in self.parts]))

    # ----- geometry -----
    @property
    def field(self) -> fields.Union:
        """The exact solid as a distance-field pytree: ``field.signed(x)`` (negative inside)
        and ``field(x) = |signed|`` for x (..., 3) in metres."""
        return self._field  # pyright: ignore[reportAttributeAccessIssue]  (set in __post_init__ (frozen dataclass))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (M,) in metres for world points (M, 3), negative inside."""
        points = np.asarray(points, np.float32).reshape(-1, 3)
        out = np.empty(len(points), np.float32)
        for i in range(0, len(points), _FIELD_CHUNK):
            chunk = points[i : i + _FIELD_CHUNK]
            # Padded to a power of two (>= 256): a handful of shapes, so a handful of compiles.
            size = min(_FIELD_CHUNK, max(256, 1 << (len(chunk) - 1).bit_length()))
            padded = np.zeros((size, 3), np.float32)
            padded[: len(chunk)] = chunk
            out[i : i + len(chunk)] = np.asarray(_signed(self._field, padded))[: len(chunk)]  # pyright: ignore[reportAttributeAccessIssue]  (set in __post_init__ (frozen dataclass))
        return out

    @property
    def extent(self) -> float:
        """Largest side of the region of interest, metres."""
        return float(np.max(self.bounds_max - self.bounds_min))

    def mesh(self):
        """All parts as one open3d ``TriangleMesh`` with per-vertex colours (overlapping
        parts are not merged: a raycast's first hit is the union's surface)."""
        meshes = [p.mesh() for p in self.parts]
        out = meshes[0]
        for m in meshes[1:]:
            out += m
        return out

    def reference_points(self, n_points: int = 20_000, seed: int = 0) -> np.ndarray:
        """The ground-truth surface: (n_points, 3) metres, uniform by area over every exposed
        surface inside the region of interest.

        A surface point is exposed when a probe ``EXPOSED_PROBE`` outside it along the
        outward normal is in free space: this drops contact faces (a leg's foot on the
        floor) and faces buried inside other primitives, which no camera can see.
        """
        if n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {n_points}")
        rng = np.random.default_rng(seed)
        collected, have = [], 0
        tris = []
        for part in self.parts:
            m = part.mesh()
            v = np.asarray(m.vertices)
            f = np.asarray(m.triangles)
            tris.append(v[f])
        tris = np.concatenate(tris)  # (T, 3, 3)
        cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        normal = cross / np.maximum(2.0 * area[:, None], 1e-30)
        prob = area / area.sum()
        for _ in range(20):
            batch = 4 * n_points
            t = rng.choice(len(tris), size=batch, p=prob)
            r1, r2 = rng.random(batch), rng.random(batch)
            s = np.sqrt(r1)
            pts = (1 - s)[:, None] * tris[t, 0] + (s * (1 - r2))[:, None] * tris[t, 1] + (s * r2)[:, None] * tris[t, 2]
            probe = self.signed_distance(pts + EXPOSED_PROBE * normal[t])
            inside_roi = np.all(
                (pts >= self.bounds_min - MESH_TOLERANCE) & (pts <= self.bounds_max + MESH_TOLERANCE), axis=1
            )
            keep = (probe > 0.5 * EXPOSED_PROBE) & inside_roi
            collected.append(pts[keep])
            have += int(keep.sum())
            if have >= n_points:
                break
        pts = np.concatenate(collected)
        if len(pts) < n_points:
            raise RuntimeError(f"scene {self.name}: found only {len(pts)} exposed surface points")
        return pts[:n_points].astype(np.float32)

    def render(self, cameras: Cameras):
        """Depth, normals and RGB from every camera of ``cameras`` (``render_views``)."""
        return render_views(self, cameras)

    # ----- cameras -----
    def input_camera(self, width: int, height: int) -> Cameras:
        """The camera of the single input photo (one view, ``width`` x ``height`` pixels)."""
        return look_at_camera(self.input_eye, self.look_at, width, height, self.fov_deg)

    def video_cameras(self, n_frames: int, width: int, height: int, preset: str | None = None, **options) -> Cameras:
        """The camera path of the synthetic video: ``n_frames`` views along ``preset``
        (default ``video_preset``) about ``look_at`` with world up +z; frame 0 is the input
        camera. ``options`` go to ``vger_jax.host.cameras.camera_path``."""
        return camera_path(
            preset or self.video_preset,
            n_frames,
            self.input_camera(width, height),
            self.look_at,
            up=(0.0, 0.0, 1.0),
            **options,
        )

    def check(self) -> None:
        """Raises ValueError if a start or goal is not in free space inside the region of
        interest, or the input camera's centre is inside a solid."""
        for label, pts in (("start", self.starts), ("goal", self.goals)):
            d = self.signed_distance(pts)
            bad = np.nonzero(d <= 0.0)[0]
            if len(bad):
                raise ValueError(f"scene {self.name}: {label}s {bad.tolist()} are inside the geometry")
            out = np.any((pts < self.bounds_min) | (pts > self.bounds_max), axis=1)
            if out.any():
                raise ValueError(f"scene {self.name}: {label}s {np.nonzero(out)[0].tolist()} are outside the bounds")
        if self.signed_distance(self.input_eye[None])[0] <= 0.0:
            raise ValueError(f"scene {self.name}: the input camera is inside the geometry")


def field_in_normalized_frame(field, similarity) -> NormalizedField | NormalizedSignedField:
    """A world-frame distance ``field`` seen in the normalised frame of ``similarity`` (a
    ``vger_jax.cloud.Similarity``: x_n = (x - center) / scale), so that the policy runs on
    the exact geometry and on a UDF in the same units (the paper's [-1, 1] scene).

    A field with ``signed`` (the analytic ones) gives a ``NormalizedSignedField``, which
    keeps it (collision checks need inside vs outside); any other (a UDF) a
    ``NormalizedField``, which has no ``signed``, so code that asks ``hasattr(f, "signed")``
    gets the truth.
    """
    cls = NormalizedSignedField if hasattr(field, "signed") else NormalizedField
    return cls(
        field=field,
        center=jnp.asarray(similarity.center, jnp.float32),
        scale=jnp.asarray(similarity.scale, jnp.float32),
    )


@struct.dataclass
class NormalizedField:
    """A world distance field in a normalised frame x_n = (x - center) / scale (``scale``
    world units per normalised unit): ``__call__`` maps (..., 3) normalised points to
    normalised unsigned distances (...,). A uniform scale keeps an exact distance exact."""

    field: Any  # a world distance field (``signed`` too for NormalizedSignedField)
    center: jax.Array
    scale: jax.Array

    def _world(self, x: jax.Array) -> jax.Array:
        return x * self.scale.astype(x.dtype) + self.center.astype(x.dtype)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.field(self._world(x)) / self.scale.astype(x.dtype)


@struct.dataclass
class NormalizedSignedField(NormalizedField):
    """``NormalizedField`` of a field with ``signed`` (negative inside), which it keeps."""

    def signed(self, x: jax.Array) -> jax.Array:
        return self.field.signed(self._world(x)) / self.scale.astype(x.dtype)
