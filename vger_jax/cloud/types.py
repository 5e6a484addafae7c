"""The point-cloud stage's value types: a cloud, the similarity that normalises it, its error.

Both dataclasses are frozen and hold read-only numpy arrays, so a cloud handed from one stage
to the next cannot be changed behind the caller's back. They compare by identity (``eq=False``):
element-wise ``==`` on arrays has no single truth value.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

# What a reconstructor's per-point confidence means (``vger_jax.host.interface`` filters by
# it; ``vger_jax.uncertainty`` turns it into an uncertainty).
CONFIDENCE_KIND_NONE = "none"  # no confidence (monocular depth); all ones
CONFIDENCE_KIND_DUST3R = "dust3r"  # DUSt3R/MASt3R: 1 + exp(x) >= 1
CONFIDENCE_KIND_VGGT = "vggt"  # VGGT depth_conf / world_points_conf: 1 + exp(x) >= 1
CONFIDENCE_KIND_SYNTHETIC = "synthetic-geometric"  # offline fusion: in [0, 1], see vger_jax.host.offline


class CloudError(ValueError):
    """A point cloud, or the file it came from, cannot be used; the message says why and where."""


def describe_source(source: str | None) -> str:
    """How messages name a cloud: its file when it has one."""
    return f"point cloud '{source}'" if source else "point cloud (in memory)"


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def _coerce_colors(colors: Any, n: int, where: str) -> np.ndarray:
    try:
        c = np.asarray(colors)
    except Exception as err:  # ragged lists and the like
        raise CloudError(f"{where}: colors are not an array ({err})") from err
    if c.shape != (n, 3):
        raise CloudError(f"{where}: colors must have shape ({n}, 3), got {c.shape}")
    if c.dtype == np.uint8:
        return _frozen(c.copy())
    if np.issubdtype(c.dtype, np.floating):
        if c.size and (not np.isfinite(c).all() or c.min() < 0.0 or c.max() > 1.0):
            raise CloudError(
                f"{where}: float colors must be finite and lie in [0, 1] "
                f"(got range [{np.nanmin(c):.4g}, {np.nanmax(c):.4g}])"
            )
        return _frozen(np.rint(c * 255.0).astype(np.uint8))
    if np.issubdtype(c.dtype, np.integer) or c.dtype == np.bool_:
        if c.size and (c.min() < 0 or c.max() > 255):
            raise CloudError(f"{where}: integer colors must lie in [0, 255] (got [{c.min()}, {c.max()}])")
        return _frozen(c.astype(np.uint8))
    raise CloudError(f"{where}: colors have unsupported dtype {c.dtype}")


def _coerce_grid(grid: Any, n: int, where: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in grid)
        exact = all(int(v) == v for v in grid)
    except (TypeError, ValueError) as err:
        raise CloudError(f"{where}: grid must be (height, width), got {grid!r}") from err
    if not exact or height < 1 or width < 1:
        raise CloudError(f"{where}: grid must be two integers >= 1 (height, width), got {grid!r}")
    if n == 0 or n % (height * width):
        raise CloudError(
            f"{where}: an organised cloud's {n} points must fill whole {height} x {width} images "
            f"(a positive multiple of {height * width})"
        )
    return height, width


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class PointCloud:
    """N points with optional per-point colour and confidence.

    Attributes:
      points: (N, 3) float32 positions, in the units of the source (metres for the shipped
        scenes; normalised units after ``normalize_cloud``). May hold NaN rows (invalid pixels
        of organised clouds) until ``drop_nonfinite``.
      colors: (N, 3) uint8 RGB, or None. Floats in [0, 1] and integers in [0, 255] are
        converted on construction.
      confidence: (N,) float32 per-point confidence (larger = more trusted), or None.
        An (N, 1) column is flattened.
      source: the file the cloud was read from, used to name it in error messages.
      grid: (height, width) when the rows are an organised depth scan: one or more images of
        height x width pixels, row-major, one after another (N a multiple of height * width,
        invalid pixels NaN rows), as an organised PCD or an NPZ of (H, W, 3) or (V, H, W, 3)
        points loads; None for an unorganised cloud. The flying-pixel filter
        (``vger_jax.cloud.flying``) needs it. A selection drops it (the rows no longer tile
        the images); so does ``drop_nonfinite`` when it removes any row.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    confidence: np.ndarray | None = None
    source: str | None = None
    grid: tuple[int, int] | None = None

    def __post_init__(self):
        where = describe_source(self.source)
        try:
            points = np.array(self.points, dtype=np.float32)
        except Exception as err:
            raise CloudError(f"{where}: points are not a numeric array ({err})") from err
        if points.ndim != 2 or points.shape[1] != 3:
            raise CloudError(f"{where}: points must have shape (N, 3), got {points.shape}")
        n = points.shape[0]
        object.__setattr__(self, "points", _frozen(points))
        if self.colors is not None:
            object.__setattr__(self, "colors", _coerce_colors(self.colors, n, where))
        if self.confidence is not None:
            try:
                conf = np.array(self.confidence, dtype=np.float32)
            except Exception as err:
                raise CloudError(f"{where}: confidence is not a numeric array ({err})") from err
            if conf.ndim == 2 and conf.shape[1] == 1:
                conf = conf[:, 0].copy()
            if conf.shape != (n,):
                raise CloudError(f"{where}: confidence must have one value per point, shape ({n},), got {conf.shape}")
            object.__setattr__(self, "confidence", _frozen(conf))
        if self.source is not None:
            object.__setattr__(self, "source", str(self.source))
        if self.grid is not None:
            object.__setattr__(self, "grid", _coerce_grid(self.grid, n, where))

    @property
    def n_images(self) -> int:
        """How many height x width images the rows hold (0 when ``grid`` is None)."""
        if self.grid is None:
            return 0
        return len(self) // (self.grid[0] * self.grid[1])

    def grid_points(self) -> np.ndarray:
        """The points as (images, height, width, 3), a read-only view; needs ``grid``."""
        if self.grid is None:
            raise CloudError(f"{describe_source(self.source)}: not an organised cloud (no grid)")
        return self.points.reshape(self.n_images, self.grid[0], self.grid[1], 3)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def __repr__(self) -> str:
        extras = [name for name in ("colors", "confidence") if getattr(self, name) is not None]
        grid = "" if self.grid is None else f", grid={self.n_images}x{self.grid[0]}x{self.grid[1]}"
        return f"PointCloud(n={len(self)}, with={extras or 'positions only'}{grid}, source={self.source!r})"

    def select(self, mask_or_index) -> PointCloud:
        """The subset picked by a boolean mask of shape (N,) or an integer index array;
        colours and confidence stay aligned with their points. The result has no ``grid``."""
        where = describe_source(self.source)
        index = np.asarray(mask_or_index)
        if index.dtype == np.bool_:
            if index.shape != (len(self),):
                raise CloudError(f"{where}: a selection mask must have shape ({len(self)},), got {index.shape}")
        elif np.issubdtype(index.dtype, np.integer) or index.size == 0:
            index = index.astype(np.intp).reshape(-1)
            if index.size and (index.max() >= len(self) or index.min() < -len(self)):
                raise CloudError(
                    f"{where}: selection index out of range for {len(self)} points (got [{index.min()}, {index.max()}])"
                )
        else:
            raise CloudError(f"{where}: select needs a bool mask or integer indices, got {index.dtype}")
        return PointCloud(
            points=self.points[index],
            colors=None if self.colors is None else self.colors[index],
            confidence=None if self.confidence is None else self.confidence[index],
            source=self.source,
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Similarity:
    """Isotropic scaling plus translation: ``x_normalised = (x - center) / scale``.

    Distances map the same way: a world distance d is d / scale in normalised units, so a UDF
    fitted in normalised space gives world distances after multiplying by ``scale``.

    Attributes:
      center: (3,) float64, the world point that maps to the origin (world units).
      scale: world units per normalised unit, > 0.
    """

    center: np.ndarray
    scale: float

    def __post_init__(self):
        center = np.array(self.center, dtype=np.float64).reshape(-1)
        if center.shape != (3,) or not np.isfinite(center).all():
            raise CloudError(f"Similarity: center must be 3 finite numbers, got {self.center!r}")
        scale = float(self.scale)
        if not (np.isfinite(scale) and scale > 0.0):
            raise CloudError(f"Similarity: scale must be finite and > 0, got {self.scale!r}")
        object.__setattr__(self, "center", _frozen(center))
        object.__setattr__(self, "scale", scale)

    @classmethod
    def identity(cls) -> Similarity:
        return cls(center=np.zeros(3), scale=1.0)

    @staticmethod
    def _out_dtype(x: np.ndarray):
        # float32 stays float32 (clouds, network inputs); anything else comes back float64.
        return x.dtype if np.issubdtype(x.dtype, np.floating) else np.float64

    def to_normalized(self, x) -> np.ndarray:
        """World points (..., 3) -> normalised points (..., 3); computed in float64."""
        x = np.asarray(x)
        return ((x.astype(np.float64) - self.center) / self.scale).astype(self._out_dtype(x))

    def to_world(self, x) -> np.ndarray:
        """Normalised points (..., 3) -> world points (..., 3); computed in float64."""
        x = np.asarray(x)
        return (x.astype(np.float64) * self.scale + self.center).astype(self._out_dtype(x))

    def distance_to_normalized(self, d):
        """World distances (any shape) -> normalised distances."""
        return np.asarray(d) / self.scale

    def distance_to_world(self, d):
        """Normalised distances (any shape, e.g. UDF values) -> world distances."""
        return np.asarray(d) * self.scale

    def to_dict(self) -> dict:
        """JSON-ready: ``{"center": [x, y, z], "scale": s}``."""
        return {"center": [float(v) for v in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> Similarity:
        try:
            return cls(center=d["center"], scale=d["scale"])
        except (KeyError, TypeError) as err:
            raise CloudError(f"Similarity.from_dict needs keys 'center' and 'scale', got {d!r}") from err
