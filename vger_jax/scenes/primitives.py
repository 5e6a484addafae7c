"""Coloured solid primitives: an exact JAX distance and a matching open3d triangle mesh each.

The distance of each primitive comes from ``vger_jax.policy.fields`` (Sphere, Box, Capsule,
Cylinder). A scene is a union of primitives; its field is ``fields.union`` of theirs, so the
policy can run on the exact geometry that the renderer draws.

Meshes are tessellated finely enough that their surface lies within ``MESH_TOLERANCE`` of
the analytic one (the flat facets of a sphere cut in 96 x 48 sag by at most about
r(1 - cos(pi/(48 sqrt 2))) = 1.1e-3 r; the scenes' radii are <= 0.35 m).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vger_jax._env import import_open3d
from vger_jax.policy import fields

# Segments around a circle (and a sphere's equator).
CIRCLE_SEGMENTS = 96
# Largest distance between a primitive's mesh and its analytic surface, metres.
MESH_TOLERANCE = 5e-4


def upright_cylinder(x: float, y: float, z0: float, z1: float, radius: float) -> fields.Cylinder:
    """A vertical capped cylinder standing from height z0 to z1 on (x, y): legs, stems, pots."""
    return fields.cylinder((x, y, z0), (x, y, z1), radius)


@dataclasses.dataclass(frozen=True)
class Part:
    """One coloured primitive of a scene.

    Attributes:
      name: label (e.g. "seat", "leg-front-left").
      shape: a Sphere, Box, Capsule or Cylinder of ``vger_jax.policy.fields``.
      color: (3,) RGB in [0, 1].
    """

    name: str
    shape: fields.Sphere | fields.Box | fields.Capsule | fields.Cylinder
    color: tuple[float, float, float]

    def __post_init__(self):
        if not isinstance(self.shape, (fields.Sphere, fields.Box, fields.Capsule, fields.Cylinder)):
            raise TypeError(f"Part {self.name!r}: unsupported shape {type(self.shape).__name__}")
        color = tuple(float(c) for c in self.color)
        if len(color) != 3 or not all(0.0 <= c <= 1.0 for c in color):
            raise ValueError(f"Part {self.name!r}: color must be 3 values in [0, 1], got {self.color}")
        object.__setattr__(self, "color", color)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (lo (3,), hi (3,)) in metres."""
        s = self.shape
        if isinstance(s, fields.Sphere):
            c, r = np.asarray(s.center, np.float64), float(s.radius)
            return c - r, c + r
        if isinstance(s, fields.Box):
            c, h = np.asarray(s.center, np.float64), np.asarray(s.half_extents, np.float64)
            return c - h, c + h
        # Capsule or cylinder: the segment's box grown by the radius (tight for axis-aligned ones).
        a, b, r = np.asarray(s.a, np.float64), np.asarray(s.b, np.float64), float(s.radius)
        return np.minimum(a, b) - r, np.maximum(a, b) + r

    def mesh(self):
        """The primitive as an open3d ``TriangleMesh`` (legacy), world coordinates, metres."""
        o3d = import_open3d()
        s = self.shape
        if isinstance(s, fields.Sphere):
            # create_sphere(resolution=n) has 2n segments around the equator.
            m = o3d.geometry.TriangleMesh.create_sphere(float(s.radius), resolution=CIRCLE_SEGMENTS // 2)
            m.translate(np.asarray(s.center, np.float64))
        elif isinstance(s, fields.Box):
            h = np.asarray(s.half_extents, np.float64)
            m = o3d.geometry.TriangleMesh.create_box(*(2.0 * h))
            m.translate(np.asarray(s.center, np.float64) - h)
        elif isinstance(s, fields.Cylinder):
            m = _cylinder_mesh(o3d, np.asarray(s.a, np.float64), np.asarray(s.b, np.float64), float(s.radius))
        else:
            m = _capsule_mesh(o3d, np.asarray(s.a, np.float64), np.asarray(s.b, np.float64), float(s.radius))
        m.compute_triangle_normals()
        m.compute_vertex_normals()
        m.paint_uniform_color(np.asarray(self.color))
        return m


def _rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +z to the unit vector ``direction`` (Rodrigues; the
    antiparallel case is a half turn about x)."""
    v = np.cross([0.0, 0.0, 1.0], direction)
    c = float(direction[2])
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _cylinder_mesh(o3d, a: np.ndarray, b: np.ndarray, radius: float):
    """A capped cylinder with axis a-b (open3d's is along z, centred at the origin)."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length <= 0:
        raise ValueError("a cylinder needs a != b")
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, length, resolution=CIRCLE_SEGMENTS, split=1)
    mesh.rotate(_rotation_z_to(axis / length), center=np.zeros(3))
    mesh.translate(0.5 * (a + b))
    return mesh


def _capsule_mesh(o3d, a: np.ndarray, b: np.ndarray, radius: float):
    """A capsule as a cylinder between two spheres (overlapping meshes: raycasting takes the
    first hit, so the union's outer surface is what renders)."""
    mesh = o3d.geometry.TriangleMesh()
    for end in (a, b):
        cap = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=CIRCLE_SEGMENTS // 2)
        cap.translate(end)
        mesh += cap
    if np.linalg.norm(b - a) > 0:
        mesh += _cylinder_mesh(o3d, a, b, radius)
    return mesh
