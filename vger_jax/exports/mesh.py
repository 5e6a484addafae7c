"""The UDF's iso-surface as a mesh that MeshLab, Blender or trimesh open: PLY, OBJ or GLB.

An unsigned distance field has no sign change at the surface itself (its zero set is where
it touches 0 from above), so marching cubes extracts the level set {f = level} for a small
``level`` > 0: a closed shell at distance ``level`` around the surface — the obstacle grown
by ``level``, what the policy sees at that clearance. Default level: two grid spacings,
so the shell is resolved by the grid (as the viewer's first iso level).

``field_on_grid`` evaluates the field (any callable ``f(x)`` on (..., 3) points, e.g. a
``vger_jax.udf.UDF`` or an analytic field) in jitted batches of one shape (one compile);
``isosurface_mesh`` runs scikit-image's marching cubes (Lewiner) on the grid, with the
triangles wound so their normals point towards larger distance (out of the obstacle);
``write_mesh`` writes through trimesh by the file's extension, atomically;
``export_udf_mesh`` does all three for a ``vger fit`` folder (or a UDF value).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.storage import atomic_write_bytes

MESH_FORMATS = (".ply", ".obj", ".glb")
DEFAULT_RESOLUTION = 128  # grid samples along the box's longest side
DEFAULT_BATCH = 65_536  # points per jitted field evaluation
LEVEL_IN_CELLS = 2.0  # default iso level, in grid spacings


@dataclasses.dataclass(frozen=True)
class Mesh:
    """A triangle mesh. vertices (V, 3) float32 in the field's units; faces (F, 3) int32;
    normals (V, 3) float32 unit, towards increasing field value; level: the iso value;
    spacing: the grid step h it was extracted at."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    level: float
    spacing: float

    def __len__(self) -> int:
        return len(self.faces)


def grid_axes(lo, hi, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample coordinates along x, y, z with one spacing h = longest side / (resolution − 1)
    covering [lo, hi] (3,) (each axis rounded up to whole steps)."""
    lo, hi = np.asarray(lo, np.float64).reshape(3), np.asarray(hi, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"the box needs finite lo < hi on every axis, got lo={lo.tolist()} hi={hi.tolist()}")
    if int(resolution) < 3:
        raise ValueError(f"resolution must be >= 3, got {resolution}")
    h = float(np.max(hi - lo)) / (int(resolution) - 1)
    counts = np.maximum(np.ceil((hi - lo) / h - 1e-9).astype(int) + 1, 2)
    return tuple(lo[i] + h * np.arange(counts[i]) for i in range(3))


_JIT: dict = {}


def evaluate_field(field: Any, points: np.ndarray, *, batch: int = DEFAULT_BATCH) -> np.ndarray:
    """field(points) for points (..., 3), float32, in jitted batches of ``batch`` points (the
    last padded), so any number of points costs one compile per field structure."""
    import jax
    import jax.numpy as jnp

    if "call" not in _JIT:
        _JIT["call"] = jax.jit(lambda f, x: f(x))
    call = _JIT["call"]
    flat = np.asarray(points, np.float32).reshape(-1, 3)
    out = np.empty(len(flat), np.float32)
    batch = max(1, min(int(batch), len(flat)))
    for start in range(0, len(flat), batch):
        block = flat[start : start + batch]
        if len(block) < batch:
            block = np.concatenate([block, np.repeat(block[-1:], batch - len(block), 0)])
        values = np.asarray(call(field, jnp.asarray(block)))
        out[start : start + batch] = values[: min(batch, len(flat) - start)]
    return out.reshape(np.shape(points)[:-1])


def field_on_grid(
    field: Any, lo, hi, resolution: int = DEFAULT_RESOLUTION, *, batch: int = DEFAULT_BATCH
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """(values (nx, ny, nz) float32 indexed [ix, iy, iz], (xs, ys, zs)) of ``field`` on the
    grid ``grid_axes(lo, hi, resolution)``."""
    axes = grid_axes(lo, hi, resolution)
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return evaluate_field(field, points, batch=batch), axes


def isosurface_mesh(values: np.ndarray, axes, level: float) -> Mesh:
    """The level set {f = level} of a grid (nx, ny, nz) sampled at ``axes`` (three evenly
    spaced 1-D arrays, one spacing), by scikit-image's marching cubes. Empty (no vertices)
    when the level is not crossed inside the grid."""
    from skimage.measure import marching_cubes

    values = np.asarray(values, np.float32)
    spacing = float(axes[0][1] - axes[0][0])
    finite = values[np.isfinite(values)]
    if finite.size == 0 or not (finite.min() < level < finite.max()):
        empty = np.zeros((0, 3), np.float32)
        return Mesh(empty, np.zeros((0, 3), np.int32), empty, float(level), spacing)
    # Non-finite samples (a diverged network) would poison the interpolation: push them far.
    values = np.where(np.isfinite(values), values, finite.max())
    # scikit-image's default winding ("descent") makes the faces' right-hand normals point
    # towards larger values; its returned vertex normals point the other way (checked on a
    # sphere's distance), so they are flipped to match the faces.
    verts, faces, normals, _ = marching_cubes(values, level=float(level), spacing=(spacing,) * 3)
    origin = np.array([a[0] for a in axes])
    return Mesh(
        vertices=(verts + origin).astype(np.float32),
        faces=faces.astype(np.int32),
        normals=(-normals).astype(np.float32),
        level=float(level),
        spacing=spacing,
    )


def default_box(field: Any) -> tuple[np.ndarray, np.ndarray]:
    """The box to mesh a ``UDF`` in: its training box (centre ± scale × config.box_margin,
    the region its queries were drawn in); outside it the network extrapolates."""
    if not (hasattr(field, "center") and hasattr(field, "scale")):
        raise ValueError("give the box (lo, hi) to mesh a field that is not a vger_jax UDF")
    center, scale = np.asarray(field.center, np.float64), float(field.scale)
    margin = float(getattr(getattr(field, "config", None), "box_margin", 1.1))
    return center - scale * margin, center + scale * margin


def udf_mesh(
    field: Any,
    *,
    level: float | None = None,
    lo=None,
    hi=None,
    resolution: int = DEFAULT_RESOLUTION,
    batch: int = DEFAULT_BATCH,
) -> Mesh:
    """The iso-surface {field = level} of a distance field in the box [lo, hi] (default:
    ``default_box``), sampled at ``resolution`` points along its longest side. level: in the
    field's units; default ``LEVEL_IN_CELLS`` grid spacings."""
    if (lo is None) != (hi is None):
        raise ValueError("give both lo and hi, or neither")
    if lo is None:
        lo, hi = default_box(field)
    values, axes = field_on_grid(field, lo, hi, resolution, batch=batch)
    h = float(axes[0][1] - axes[0][0])
    level = LEVEL_IN_CELLS * h if level is None else float(level)
    if not (np.isfinite(level) and level > 0):
        raise ValueError(f"the iso level of an unsigned distance field must be finite and > 0, got {level}")
    return isosurface_mesh(values, axes, level)


def mesh_bytes(mesh: Mesh, file_type: str) -> bytes:
    """The mesh encoded by trimesh as ``ply`` (binary), ``obj`` or ``glb``."""
    import trimesh

    tm = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, vertex_normals=mesh.normals, process=False)
    data = tm.export(file_type=file_type)
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> Path:
    """Writes ``mesh`` to ``path`` (.ply, .obj or .glb by its extension), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_FORMATS:
        raise ValueError(f"{path}: a mesh is written as {', '.join(MESH_FORMATS)}, not {suffix or 'no extension'!r}")
    if len(mesh.faces) == 0:
        raise ValueError(
            f"{path}: the iso-surface at level {mesh.level:g} is empty (the field never crosses it "
            "in the box); choose a level between the field's smallest and largest values there"
        )
    return atomic_write_bytes(path, mesh_bytes(mesh, suffix[1:]))


def export_udf_mesh(
    source: Any,
    path: str | os.PathLike,
    *,
    level: float | None = None,
    lo=None,
    hi=None,
    resolution: int = DEFAULT_RESOLUTION,
    batch: int = DEFAULT_BATCH,
) -> dict:
    """The UDF's iso-surface written to ``path`` (.ply/.obj/.glb).

    source: a ``vger fit`` folder (``udf.json`` ...), or a field value (a ``UDF``, or any
    callable ``f(x)`` on (..., 3) points with lo and hi given). Returns what was written:
    {"path", "level", "spacing", "vertices", "faces", "box", "units"}.
    """
    if isinstance(source, (str, os.PathLike)):
        from vger_jax.udf.model import UDF

        field = UDF.load(source)
        origin = str(source)
    else:
        field, origin = source, type(source).__name__
    mesh = udf_mesh(field, level=level, lo=lo, hi=hi, resolution=resolution, batch=batch)
    if lo is None:
        lo, hi = default_box(field)
    written = write_mesh(path, mesh)
    return {
        "path": str(written),
        "source": origin,
        "level": mesh.level,
        "spacing": mesh.spacing,
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "box": [np.asarray(lo, float).tolist(), np.asarray(hi, float).tolist()],
        "units": "the cloud's units (the field's own)",
        "note": f"the level set f = {mesh.level:.4g}: the obstacle grown by that distance (an unsigned field has "
        "no sign change at the surface itself)",
    }
