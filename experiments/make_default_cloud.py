"""Writes vger_jax/data/default_cloud.ply: a synthetic tabletop scene, deterministically.

The scene (metres, z up, floor at z = 0): a floor patch, a table (top slab on four legs), and
a box and a sphere standing on the table top. Points are spread uniformly by area over all
surfaces: each primitive gets a share of the points proportional to its area, then samples
its faces uniformly. No real capture is involved; the PLY header says so.

    python experiments/make_default_cloud.py [--out PATH] [--n-points N] [--seed S]
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from vger_jax.cloud import PointCloud, save_cloud
from vger_jax.cloud.io import default_cloud_path

COMMENT = "synthetic: vger_jax default cloud (sampled from analytic primitives)"

TABLE_HEIGHT = 0.76  # m, top surface
TOP_THICKNESS = 0.04  # m
TOP_SIZE = (0.80, 0.60)  # m, x by y
LEG_WIDTH = 0.04  # m, square section
BOX_SIZE = (0.20, 0.15, 0.12)  # m
SPHERE_RADIUS = 0.08  # m
FLOOR_SIZE = (1.10, 0.90)  # m


@dataclasses.dataclass(frozen=True)
class Config:
    out: Path = default_cloud_path()  # where the PLY goes
    n_points: int = 10_000  # |P| of the paper's Table A1
    seed: int = 0  # numpy default_rng seed


@dataclasses.dataclass(frozen=True)
class Rect:
    """A planar rectangle: corner + two edge vectors (m); samples u*e1 + v*e2, u, v ~ U(0, 1)."""

    corner: tuple
    e1: tuple
    e2: tuple
    color: tuple

    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.e1, self.e2)))

    def sample(self, rng, n):
        uv = rng.random((n, 2))
        e1, e2 = np.asarray(self.e1), np.asarray(self.e2)
        return np.asarray(self.corner) + uv[:, :1] * e1 + uv[:, 1:] * e2


@dataclasses.dataclass(frozen=True)
class Sphere:
    center: tuple
    radius: float
    color: tuple

    def area(self) -> float:
        return 4.0 * np.pi * self.radius**2

    def sample(self, rng, n):
        # A normalised Gaussian is uniform on the sphere.
        d = rng.standard_normal((n, 3))
        return np.asarray(self.center) + self.radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def box_faces(lo, hi, color, skip=()):
    """The axis-aligned box [lo, hi] as six Rects; ``skip`` names faces ('-z', '+x', ...) that
    touch another surface and so are not visible."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    faces = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        e1, e2 = np.zeros(3), np.zeros(3)
        e1[a], e2[b] = size[a], size[b]
        for sign, base in (("-", lo), ("+", hi)):
            if f"{sign}{'xyz'[axis]}" in skip:
                continue
            corner = lo.copy()
            corner[axis] = base[axis]
            faces.append(Rect(tuple(corner), tuple(e1), tuple(e2), color))
    return faces


def scene_primitives():
    top_z0 = TABLE_HEIGHT - TOP_THICKNESS
    hx, hy = TOP_SIZE[0] / 2, TOP_SIZE[1] / 2
    fx, fy = FLOOR_SIZE[0] / 2, FLOOR_SIZE[1] / 2
    prims = [Rect((-fx, -fy, 0.0), (2 * fx, 0, 0), (0, 2 * fy, 0), (128, 128, 124))]
    prims += box_faces((-hx, -hy, top_z0), (hx, hy, TABLE_HEIGHT), (150, 105, 60))
    inset = 0.03  # m, legs stand in from the top's edge
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - inset - LEG_WIDTH / 2), sy * (hy - inset - LEG_WIDTH / 2)
            w = LEG_WIDTH / 2
            lo, hi = (cx - w, cy - w, 0.0), (cx + w, cy + w, top_z0)
            prims += box_faces(lo, hi, (95, 65, 40), skip=("-z", "+z"))
    bx, by, bz = BOX_SIZE
    box_c = (-0.16, 0.06)
    prims += box_faces(
        (box_c[0] - bx / 2, box_c[1] - by / 2, TABLE_HEIGHT),
        (box_c[0] + bx / 2, box_c[1] + by / 2, TABLE_HEIGHT + bz),
        (200, 40, 35),
        skip=("-z",),
    )
    prims.append(Sphere((0.18, -0.08, TABLE_HEIGHT + SPHERE_RADIUS), SPHERE_RADIUS, (40, 80, 200)))
    return prims


def sample_scene(n_points: int = 10_000, seed: int = 0) -> PointCloud:
    """(n_points, 3) float32 surface samples of the tabletop scene (m), with uint8 colours."""
    rng = np.random.default_rng(seed)
    prims = scene_primitives()
    areas = np.array([p.area() for p in prims])
    # Largest-remainder rounding: counts proportional to area that sum to n_points exactly.
    share = areas / areas.sum() * n_points
    counts = np.floor(share).astype(int)
    counts[np.argsort(share - counts)[::-1][: n_points - counts.sum()]] += 1
    points = [p.sample(rng, k) for p, k in zip(prims, counts)]
    colors = [np.tile(np.asarray(p.color, np.uint8), (k, 1)) for p, k in zip(prims, counts)]
    return PointCloud(points=np.concatenate(points), colors=np.concatenate(colors))


def main(config: Config) -> Path:
    cloud = sample_scene(config.n_points, config.seed)
    path = save_cloud(config.out, cloud, comments=(COMMENT,))
    print(f"wrote {len(cloud)} points to {path} ({path.stat().st_size} bytes)")
    return path


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Config))
