"""The free space an organised depth scan saw: in front of its measured surface, pixel by pixel.

An organised scan of one view (``PointCloud.grid`` = (H, W), every pixel a row, NaN where there
was no return) in its sensor's frame lies on the pixel rays of a pinhole camera at the origin:
u = fx x/z + cx, v = fy y/z + cy. ``seen_space`` recovers fx, fy, cx, cy by least squares from
the finite pixels and accepts the scan only when every pixel fits (the 99th percentile of the
reprojection residual within ``PINHOLE_MAX_RESIDUAL_PX``; PCL's Kinect and stereo test scans fit
to 2e-4 and 0.02 px). ``SeenSpace.contains(x)``: x projects into the image, its pixel has a
return, and x is nearer the sensor than that return along the ray, i.e. the sensor saw through
x. Space behind a wall, inside a cabinet or outside the image is unobserved: random starts drawn
there (``vger rollout --random-starts``) are places a robot cannot be known to be.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vger_jax.cloud.types import PointCloud

# A scan is taken as one pinhole view in its sensor's frame when the 99th percentile of its
# pixels' reprojection residual is at most this many pixels.
PINHOLE_MAX_RESIDUAL_PX = 0.5
# Fewer finite pixels than this: no fit is attempted.
MIN_PIXELS = 100


@dataclasses.dataclass(frozen=True)
class SeenSpace:
    """A pinhole view (``fx``, ``fy``, ``cx``, ``cy`` in pixels, sensor at the origin looking
    along +z) and its measured depth z per pixel (H, W), NaN where there was no return;
    ``residual_px``: the 99th percentile of the fit's reprojection residual."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth: np.ndarray = dataclasses.field(repr=False)
    residual_px: float = 0.0

    def contains(self, x, margin: float = 0.0) -> np.ndarray:
        """(N,) bool for points ``x`` (N, 3) in the scan's frame: seen free space, at least
        ``margin`` (along z) in front of the return of the pixel they project to."""
        x = np.asarray(x, np.float64).reshape(-1, 3)
        height, width = self.depth.shape
        z = x[:, 2]
        ahead = z > 0
        safe_z = np.where(ahead, z, 1.0)
        iu = np.rint(self.fx * x[:, 0] / safe_z + self.cx)
        iv = np.rint(self.fy * x[:, 1] / safe_z + self.cy)
        inside = ahead & (iu >= 0) & (iu < width) & (iv >= 0) & (iv < height)
        out = np.zeros(len(x), bool)
        d = self.depth[iv[inside].astype(int), iu[inside].astype(int)]
        out[inside] = np.isfinite(d) & (z[inside] < d - margin)
        return out


def seen_space(cloud: PointCloud) -> SeenSpace | None:
    """The ``SeenSpace`` of an organised one-view scan in its sensor's frame, or None when
    ``cloud`` is not one (no grid, several views, too few pixels, or pixels off a pinhole
    model: a cloud moved out of its sensor's frame)."""
    if cloud.grid is None or cloud.n_images != 1:
        return None
    height, width = cloud.grid
    pts = np.asarray(cloud.points, np.float64).reshape(height, width, 3)
    finite = np.all(np.isfinite(pts), axis=-1) & (pts[..., 2] > 0)
    if finite.sum() < MIN_PIXELS:
        return None
    v, u = np.nonzero(finite)
    x, y, z = pts[finite].T
    (fx, cx), *_ = np.linalg.lstsq(np.stack([x / z, np.ones_like(z)], 1), u.astype(np.float64), rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(np.stack([y / z, np.ones_like(z)], 1), v.astype(np.float64), rcond=None)
    residual = np.hypot(u - (fx * x / z + cx), v - (fy * y / z + cy))
    r99 = float(np.percentile(residual, 99))
    if not r99 <= PINHOLE_MAX_RESIDUAL_PX:
        return None
    depth = np.where(finite, pts[..., 2], np.nan)
    return SeenSpace(float(fx), float(fy), float(cx), float(cy), depth, r99)


__all__ = ["MIN_PIXELS", "PINHOLE_MAX_RESIDUAL_PX", "SeenSpace", "seen_space"]
