"""Flying pixels out of an organised depth scan, on its pixel grid, before the NaN rows go.

A depth sensor's pixel that straddles a depth edge reads a depth between the near and the far
side (mixed returns of a time-of-flight pixel, a stereo window across the edge): a point in
free space between the two surfaces. In 3D it lies on the line from its near neighbour to its
far one, so it looks like a steep surface, and a density test cannot tell it from a real
surface seen at a grazing angle (EXPERIMENTS.md, section 5). On the pixel grid it can be told:
a real surface pixel has neighbours on its own surface, one pixel footprint away, while a
flying pixel's neighbours across the edge are a fraction of the jump away and those along the
edge read other, independent depths.

The test, per pixel p of each image:

* the pixel footprint s(p): the median, over the valid pixels of the (2r+1)² window around p
  (r = ``WINDOW_RADIUS``), of each pixel's smallest 3D distance to a valid 4-neighbour. It
  grows with the range (and the noise), so the test is range-aware without knowing where the
  sensor was: it works on clouds in the world frame and on several views one after another;
* p's support: how many of its 8 neighbours lie within ``factor`` · s(p) of it in 3D;
* p is kept when its support is at least ``min_support``.

A pixel on a surface has 8 supporting neighbours (5 at an image border, about 3–5 at an edge,
2 on a one-pixel-wide line); a pixel isolated by no-return neighbours has none and goes too.
Scale-free: the same on world metres and on normalised units.

Ramps (``ramps=True``): a surface seen at a grazing angle is stretched along one image
direction, so its neighbours along it lie several footprints away and the support test drops
it like a flying pixel. On the grid the two differ: along the stretched direction the grazing
surface is a *ramp*, five pixels p - 2d, p - d, p, p + d, p + 2d with steps of about one length
(the longest at most ``RAMP_RATIO`` times the shortest) on a nearly straight line (the bend
|a - 2p + b| at most ``RAMP_BEND`` |b - a|), while a flying pixel sits inside a *step*: its own
two steps are fractions of the depth jump and the steps beyond them one footprint on each
surface. A pixel that fails the support test is kept when it lies on a ramp along some
direction d (axial or diagonal) and both its neighbours across d support it (within
``factor`` · s(p): the surface continues sideways). A flying pixel's neighbours across the edge
are on the two surfaces, so neither condition holds for it; one to two pixels of mixed depth
at an edge cannot make five steps of one length.

Stretched runs (``stretched=True``): where the depth noise is of the size of a grazing
surface's steps (a wall at 80° seen from 2 m, steps of 5 footprints and noise of 1.6), the
ramp test's step ratio and bend fail on it too. What still marks it is that the whole window
is stretched: the median over p's window of the 3D steps along an image axis (both ways), s_d(p), is
at least ``STRETCH_MIN`` s(p). A pixel is the centre of a stretched run along d when the
``STRETCH_RUN`` pixels on each side of it along d are valid, each step of the run is at most
``STRETCH_STEP`` s_d(p), and the bend at p is at most ``STRETCH_BEND`` |b - a|; all the run's
pixels are kept (so a surface keeps its last pixels before its silhouette). At a depth edge
the window's median step across the edge is the surfaces' own footprint (most of the window
lies on one side or the other), so a flying pixel's step, a fraction of the jump, fails. A
pixel between two views' worth of evidence does not need it: measured, it lets a few flying
pixels through on multi-view scans (EXPERIMENTS.md 5.8), so ``UDFConfig.quick`` uses it on
single-view grids only (``flying_stretched = "single_view"``).

Depth levels (``level_step``): a structured-light or stereo sensor measures disparity in steps,
so its depths take discrete levels whose spacing grows with the range (the Kinect office scan of
EXPERIMENTS.md 7: 125 levels, 1.2 cm apart at 2 m and 7.5 cm at 5 m, against a pixel footprint
of 1 cm there). A return one level off its neighbours (the sensor's noise at that range) then
lies several footprints from all of them and fails the support test although it is a return of
the surface; a flying pixel lies a fraction of the edge's jump off, which is no level of the
sensor's. ``depth_level_step`` finds the levels of each view from the scan alone: the depth w
of the view's fitted projection (``cloud.carving.fit_view_projection``), sorted, splits into
levels at relative gaps above ``LEVEL_GAP``; the view is quantized when the levels of at least
``LEVEL_MIN_PIXELS`` returns whose relative span is at most ``LEVEL_SPAN`` hold ``LEVEL_COVER``
of its returns and there are at least ``LEVEL_MIN_COUNT`` of them. The step is a power law of
the depth, c w^k, fitted in log-log to the spacings of adjacent levels (k = 2.0 on both PCL scans, as disparity quantization gives; spacings that skip
levels no return fell on are left out), and the view is quantized only if that law explains
``LEVEL_FIT_MIN_USED`` of the spacings with a p90 log residual of at most
``LEVEL_FIT_MAX_RESIDUAL`` (a noise-free scene's flat faces facing the image give a few depths
with no such law). The step is read at the pixel's depth as a 3D length along its ray; the
support radius is ``factor`` · s(p) plus that step, so a neighbour one level off supports p and
one two levels off does not. On a sensor without levels (continuous noise, the suite's sensor
model, any view that is not a pinhole image) the step is 0 and the filter is unchanged. A
noise-free plane tilted about an image axis has levels too (its depth is constant down each
column and its inverse depth affine in the pixel, as a disparity is) and reads as quantized: on
such a synthetic grid the support radius reaches the next column, and the plane is kept.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vger_jax.cloud.carving import PROJECTION_MAX_RESIDUAL_PX, fit_view_projection
from vger_jax.cloud.types import CloudError, PointCloud, describe_source

WINDOW_RADIUS = 2  # the footprint window is 5 x 5 pixels
RAMP_RATIO = 2.0  # along a ramp the longest of its four steps is at most this times the shortest
RAMP_BEND = 0.25  # and |a - 2p + b| (a, b the neighbours along it) at most this times |b - a|
AFFINE_MAX_VARIANCE = 0.25  # the affine fit moves p only where its estimate's noise variance is at most this x p's own
STRETCH_MIN = 1.5  # a stretched run: the window's step along its image axis is >= this x s(p)
STRETCH_STEP = 1.5  # each of the run's steps at most this x that window step
STRETCH_BEND = 0.5  # and |a - 2p + b| at most this x |b - a| at the run's centre
STRETCH_RUN = 2  # pixels on each side of the centre: a run is 2 x this + 1 pixels
LEVEL_GAP = 3e-5  # sorted depths more than this relative gap apart lie on different depth levels
LEVEL_SPAN = 1e-5  # a depth level's relative span (max - min) / max is at most this
LEVEL_MIN_PIXELS = 3  # a level holds at least this many returns ...
LEVEL_COVER = 0.99  # ... and such levels hold at least this share of a quantized view's returns
LEVEL_MIN_COUNT = 16  # a quantized view has at least this many levels
LEVEL_MISSING = 1.5  # a spacing over this x the fitted step skips levels no return fell on
LEVEL_FIT_ROUNDS = 3  # fits of the step's power law, each without the former's skipping spacings
LEVEL_FIT_MIN_USED = 0.75  # a quantized view's law explains at least this share of its spacings ...
LEVEL_FIT_MAX_RESIDUAL = 0.1  # ... their p90 |log(spacing / law)| at most this (PCL scans: 0.02-0.04)

# (dy, dx) of the 8 neighbours; the first four are the 4-neighbours.
_OFFSETS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _neighbour_distances(grid: np.ndarray) -> np.ndarray:
    """(8, V, H, W) 3D distance from each pixel to each neighbour; NaN where either is invalid
    or the neighbour is outside the image."""
    v, h, w, _ = grid.shape
    padded = np.pad(grid, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    out = np.empty((len(_OFFSETS), v, h, w), np.float64)
    for k, (dy, dx) in enumerate(_OFFSETS):
        other = padded[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        out[k] = np.sqrt(((other - grid) ** 2).sum(axis=-1))
    return out


def _window_median(values: np.ndarray, radius: int) -> np.ndarray:
    """(V, H, W) NaN-ignoring median over each pixel's (2 radius + 1)² window (NaN where the
    window holds no value); values (V, H, W), or (V, H, W, K) for K values a pixel, all of
    them in the median."""
    v, h, w = values.shape[:3]
    pad = ((0, 0), (radius, radius), (radius, radius)) + ((0, 0),) * (values.ndim - 3)
    padded = np.pad(values, pad, constant_values=np.nan)
    side = 2 * radius + 1
    windows = np.lib.stride_tricks.sliding_window_view(padded, (side, side), axis=(1, 2))  # (V, H, W, [K,] side, side)
    stacked = windows.reshape(v, h, w, -1)
    out = np.full((v, h, w), np.nan)
    has = np.isfinite(stacked).any(axis=-1)
    out[has] = np.nanmedian(stacked[has], axis=-1)
    return out


def _footprint(dist: np.ndarray) -> np.ndarray:
    """(V, H, W) pixel footprint s(p) from the (8, V, H, W) neighbour distances (module docstring)."""
    nearest4 = np.full(dist.shape[1:], np.nan)
    has4 = np.isfinite(dist[:4]).any(axis=0)
    nearest4[has4] = np.nanmin(dist[:4][:, has4], axis=0)
    return _window_median(nearest4, WINDOW_RADIUS)


def _prepared_grid(grid, factor: float, what: str) -> tuple[np.ndarray, bool, np.ndarray]:
    """(g (V, H, W, 3) float64 with NaN at every invalid pixel, single, valid (V, H, W)):
    ``grid`` checked ((H, W, 3) or (V, H, W, 3) points, ``factor`` finite and > 0; errors name
    ``what``); a partly finite pixel is no return."""
    g = np.asarray(grid, np.float64)
    single = g.ndim == 3
    if single:
        g = g[None]
    if g.ndim != 4 or g.shape[-1] != 3:
        raise CloudError(f"{what}: the grid must be (H, W, 3) or (V, H, W, 3) points, got {g.shape}")
    if not (np.isfinite(factor) and factor > 0):
        raise CloudError(f"{what}: factor must be finite and > 0, got {factor}")
    valid = np.asarray(np.isfinite(g).all(axis=-1))
    return np.where(valid[..., None], g, np.nan), single, valid


# Line directions of the ramp test and, for each, the direction across it.
_LINES = (((0, 1), (1, 0)), ((1, 0), (0, 1)), ((1, 1), (1, -1)), ((1, -1), (1, 1)))


def _shifter(g: np.ndarray, pad: int):
    """``at(dy, dx)``: the (V, H, W, 3) grid of each pixel's neighbour at offset (dy, dx),
    |dy|, |dx| <= pad, NaN beyond the image."""
    v, h, w, _ = g.shape
    padded = np.pad(g, ((0, 0), (pad, pad), (pad, pad), (0, 0)), constant_values=np.nan)
    return lambda dy, dx: padded[:, pad + dy : pad + dy + h, pad + dx : pad + dx + w]


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt((x**2).sum(axis=-1))


def _ramp_pixels(g: np.ndarray, footprint: np.ndarray, factor: float) -> np.ndarray:
    """(V, H, W) bool: pixels on a ramp along some line direction whose two neighbours across
    that direction lie within ``factor`` · footprint (module docstring, "Ramps")."""
    at, norm = _shifter(g, 2), _norm
    out = np.zeros(g.shape[:3], bool)
    with np.errstate(invalid="ignore"):
        for (dy, dx), (cy, cx) in _LINES:
            a, b, a2, b2 = at(-dy, -dx), at(dy, dx), at(-2 * dy, -2 * dx), at(2 * dy, 2 * dx)
            steps = np.stack([norm(g - a), norm(b - g), norm(a - a2), norm(b2 - b)])
            ramp = np.isfinite(steps).all(axis=0)
            ramp &= steps.max(axis=0) <= RAMP_RATIO * steps.min(axis=0)
            ramp &= norm(a - 2.0 * g + b) <= RAMP_BEND * norm(b - a)
            across = (norm(at(-cy, -cx) - g) <= factor * footprint) & (norm(at(cy, cx) - g) <= factor * footprint)
            out |= ramp & across  # NaN compares False
    return out


def _stretched_run_pixels(g: np.ndarray, dist: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """(V, H, W) bool: the pixels of stretched runs (module docstring, "Stretched runs")."""
    v, h, w, _ = g.shape
    pad = STRETCH_RUN
    at, norm = _shifter(g, pad), _norm
    out = np.zeros((v, h, w), bool)
    with np.errstate(invalid="ignore"):  # NaN compares False
        for dy, dx in (line for line, _ in _LINES):
            # s_d(p): the window median of the steps along this image axis, both ways
            along, against = dist[_OFFSETS.index((dy, dx))], dist[_OFFSETS.index((-dy, -dx))]
            axis_step = _window_median(np.stack([along, against], axis=-1), WINDOW_RADIUS)
            centre = axis_step >= STRETCH_MIN * footprint
            for sign in (1, -1):
                previous = g
                for t in range(1, STRETCH_RUN + 1):
                    following = at(sign * t * dy, sign * t * dx)
                    centre &= norm(following - previous) <= STRETCH_STEP * axis_step
                    previous = following
            a, b = at(-dy, -dx), at(dy, dx)
            centre &= norm(a - 2.0 * g + b) <= STRETCH_BEND * norm(b - a)
            # every pixel of a centre's run: the centre shifted by -RUN..RUN along the axis
            centres = np.pad(centre, ((0, 0), (pad, pad), (pad, pad)), constant_values=False)
            for t in range(-STRETCH_RUN, STRETCH_RUN + 1):
                out |= centres[:, pad + t * dy : pad + t * dy + h, pad + t * dx : pad + t * dx + w]
    return out


@dataclasses.dataclass(frozen=True)
class DepthLevels:
    """The depth levels of an organised grid's views (``depth_level_step``).

    step: (V, H, W) the 3D length, in the grid's units, of one depth level along each pixel's
    ray; 0 at pixels without a return and on views without levels. views: one record a view,
    {"quantized", "levels", "step_power", "step_residual_p90", "step_min", "step_max"} (the
    fitted power k of the step in the depth, the p90 of the spacings' |log| residual from it;
    steps in the grid's units; None when not reached), for reports."""

    step: np.ndarray
    views: tuple[dict, ...]


def _view_levels(view: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, dict]:
    out = np.zeros(valid.shape)
    record: dict = {
        "quantized": False,
        "levels": 0,
        "step_power": None,
        "step_residual_p90": None,
        "step_min": None,
        "step_max": None,
    }
    fit = fit_view_projection(view)
    if fit is None or fit[1] > PROJECTION_MAX_RESIDUAL_PX:
        return out, record
    P = fit[0]
    x = view[valid]
    w = np.c_[x, np.ones(len(x))] @ P[2]
    if not (w > 0).all():  # a return behind its own camera: not one pinhole view
        return out, record
    order = np.argsort(w)
    ws = w[order]
    split = np.flatnonzero(np.diff(ws) > LEVEL_GAP * ws[1:]) + 1
    starts, ends = np.r_[0, split], np.r_[split, len(ws)]
    low, high, counts = ws[starts], ws[ends - 1], ends - starts
    level = (counts >= LEVEL_MIN_PIXELS) & (high - low <= LEVEL_SPAN * high)
    record["levels"] = int(level.sum())
    if level.sum() < LEVEL_MIN_COUNT or counts[level].sum() < LEVEL_COVER * len(ws):
        return out, record
    # The step as a power law of the depth, step = c w^k, fitted in log-log to the spacings of
    # adjacent levels; a spacing over LEVEL_MISSING x the fit spans missing levels (no return
    # there) and is left out of the next fit, so a lone object between far-apart levels gets
    # the step of its own depth.
    centre = 0.5 * (low + high)[level]
    log_w, log_gap = np.log(0.5 * (centre[1:] + centre[:-1])), np.log(np.diff(centre))
    use = np.ones(len(log_gap), bool)
    for _ in range(LEVEL_FIT_ROUNDS):
        k, log_c = np.polyfit(log_w[use], log_gap[use], 1)
        use = log_gap <= log_c + k * log_w + np.log(LEVEL_MISSING)
        if use.sum() < 2:
            break
    # A sensor's steps follow the law closely; the few depths of a noise-free scene's flat faces
    # (several facing the image) do not.
    if use.sum() < 2:
        return out, record
    residual = float(np.percentile(np.abs(log_gap - log_c - k * log_w)[use], 90))
    record.update(step_residual_p90=residual)
    if use.mean() < LEVEL_FIT_MIN_USED or residual > LEVEL_FIT_MAX_RESIDUAL:
        return out, record
    _, _, vt = np.linalg.svd(P)
    if abs(vt[-1, 3]) < 1e-12 * np.abs(vt[-1, :3]).max():  # a camera at infinity: no pinhole
        return out, record
    camera = vt[-1, :3] / vt[-1, 3]  # P's null space: the camera centre, w(camera) = 0
    step_w = np.exp(log_c) * w**k
    # w is linear and 0 at the camera, so a depth step dw at x is |x - camera| dw / w along the ray
    out[valid] = step_w * np.linalg.norm(x - camera, axis=1) / w
    record.update(
        quantized=True, step_power=float(k), step_min=float(out[valid].min()), step_max=float(out[valid].max())
    )
    return out, record


def depth_level_step(grid: np.ndarray) -> DepthLevels:
    """The depth levels of a quantized sensor in each view of an organised grid ((H, W, 3) or
    (V, H, W, 3) points as the sensor gave them, NaN where no return; module docstring, "Depth
    levels"). An (H, W, 3) grid gives a (1, H, W) step."""
    g, _, valid = _prepared_grid(grid, 1.0, "depth levels")
    views = [_view_levels(g[i], valid[i]) for i in range(len(g))]
    return DepthLevels(step=np.stack([v[0] for v in views]), views=tuple(v[1] for v in views))


def flying_pixel_grid_mask(
    grid: np.ndarray,
    factor: float,
    min_support: int,
    ramps: bool = False,
    stretched: bool = False,
    level_step: np.ndarray | None = None,
) -> np.ndarray:
    """(V, H, W) bool, True for the valid pixels to keep (see the module docstring).

    grid: (V, H, W, 3) or (H, W, 3) points of organised images, NaN (any coordinate) for no
    return; an (H, W, 3) grid gives an (H, W) mask. factor > 0: the support radius in pixel
    footprints; min_support in 1..8: supporting neighbours needed; ramps: also keep the
    unsupported pixels of surfaces seen at a grazing angle (module docstring, "Ramps");
    stretched: also keep the pixels of stretched runs, grazing surfaces whose depth noise
    breaks the ramp test (module docstring, "Stretched runs"); level_step: the grid's depth
    levels (``depth_level_step(grid).step``, (V, H, W) or (H, W)), added to the support radius
    (module docstring, "Depth levels"); None computes them, zeros turn them off.
    """
    g, single, valid = _prepared_grid(grid, factor, "flying-pixel filter")
    if int(min_support) != min_support or not 1 <= min_support <= 8:
        raise CloudError(f"flying-pixel filter: min_support must be an integer in 1..8, got {min_support}")
    if level_step is None:
        level_step = depth_level_step(g).step
    level_step = np.asarray(level_step, np.float64).reshape(g.shape[:3])
    dist = _neighbour_distances(g)
    footprint = _footprint(dist)
    with np.errstate(invalid="ignore"):
        support = (dist <= (factor * footprint + level_step)[None]).sum(axis=0)  # NaN compares False
    keep = valid & (support >= min_support)
    if stretched:
        keep |= valid & _stretched_run_pixels(g, dist, footprint)
    if ramps:
        keep |= valid & _ramp_pixels(g, footprint, factor)
    return keep[0] if single else keep


def flying_pixel_mask(
    cloud: PointCloud,
    factor: float,
    min_support: int,
    ramps: bool = False,
    stretched: bool = False,
    level_step: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool over ``cloud``'s rows: True for the finite points the filter keeps, False for
    flying pixels and for non-finite rows. ``cloud`` must be organised (``cloud.grid``); the
    other arguments as ``flying_pixel_grid_mask``'s."""
    if cloud.grid is None:
        raise CloudError(
            f"{describe_source(cloud.source)}: the flying-pixel filter needs an organised cloud "
            "(PointCloud.grid = (height, width)); this one has no pixel grid"
        )
    return flying_pixel_grid_mask(cloud.grid_points(), factor, min_support, ramps, stretched, level_step).reshape(-1)


def pixel_footprint(grid: np.ndarray) -> np.ndarray:
    """(V, H, W) pixel footprint s(p) of an organised grid ((H, W, 3) or (V, H, W, 3) points,
    NaN where no return; module docstring), in the grid's units; NaN where it has none."""
    g, _, _ = _prepared_grid(grid, 1.0, "pixel footprint")
    return _footprint(_neighbour_distances(g))


def _surface_neighbours(g: np.ndarray, footprint: np.ndarray, factor: float, radius: int):
    """Yields ((dy, dx), other, near) for every pixel of p's (2 radius + 1)² window, p itself
    included: other (V, H, W, 3) that pixel's point relative to p's, near (V, H, W) whether it
    lies on p's surface, within ``factor`` · s(p) · max(|dy|, |dx|, 1) of p."""
    v, h, w, _ = g.shape
    padded = np.pad(g, ((0, 0), (radius, radius), (radius, radius), (0, 0)), constant_values=np.nan)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            other = padded[:, radius + dy : radius + dy + h, radius + dx : radius + dx + w] - g  # relative to p
            with np.errstate(invalid="ignore"):
                near = np.sqrt((other**2).sum(-1)) <= factor * footprint * max(abs(dy), abs(dx), 1)
            yield (dy, dx), other, near


def plane_smoothing_support(grid: np.ndarray, factor: float, radius: int = WINDOW_RADIUS) -> np.ndarray:
    """(V, H, W): the share of each pixel's (2 radius + 1)² − 1 window neighbours that
    ``plane_smoothed_grid`` takes into its plane fit (on p's surface, see ``_surface_neighbours``);
    0 at pixels without a return. grid and factor as for ``plane_smoothed_grid``."""
    g, _, _ = _prepared_grid(grid, factor, "plane smoothing support")
    count = np.zeros(g.shape[:3])
    for offset, _, near in _surface_neighbours(g, _footprint(_neighbour_distances(g)), factor, radius):
        if offset != (0, 0):
            count += near
    return count / ((2 * radius + 1) ** 2 - 1)


SMOOTH_FITS = ("affine", "plane")


def plane_smoothed_grid(
    grid: np.ndarray, factor: float, radius: int = WINDOW_RADIUS, fit: str = "affine"
) -> np.ndarray:
    """(V, H, W, 3): each valid pixel moved onto the local surface fitted to itself and the
    pixels of its (2 radius + 1)² window that lie on its surface, those within ``factor``
    · s(p) · max(|dy|, |dx|) of it (s(p) the pixel footprint of ``flying_pixel_grid_mask``).
    Depth edges are not crossed; NaN pixels stay NaN. grid as in ``flying_pixel_grid_mask``.

    fit:
      * ``"affine"`` (default): the point as an affine function of the pixel offset,
        x(dy, dx) = c + a dx + b dy, fitted by least squares to the surface neighbours and read
        at (0, 0): a first-order local regression on the pixel grid. It is unbiased on a plane
        whatever the ratio of depth noise to pixel footprint, and shrinks the noise by about
        the square root of the points in the fit. Pixels stay where their neighbours do not
        span two pixel directions (fewer than 3, or all on one image line), or where the fit
        would extrapolate: where the variance of its estimate at p, (G^-1)_00 of the offsets'
        Gram matrix in units of one pixel's noise variance, exceeds ``AFFINE_MAX_VARIANCE``
        (1/4; a full 5 x 5 window gives 1/25, a corner of a 3 x 3 patch 4/9). Without that
        bound one far neighbour at the edge of the support can throw p several centimetres
        off its surface (a phantom in the table's single view, EXPERIMENTS.md 5.8).
      * ``"plane"``: the plane of least orthogonal distance (the smallest principal axis of
        the neighbours' scatter) and p moved onto it along its normal; pixels with fewer than
        3 neighbours stay. Where the depth noise is larger than the window's extent across the
        surface, that plane takes its normal from the noise and leaves the noise in
        (EXPERIMENTS.md 5.8); kept for the records before it.
    """
    g, single, valid = _prepared_grid(grid, factor, "plane smoothing")
    if fit not in SMOOTH_FITS:
        raise CloudError(f"plane smoothing: fit must be one of {SMOOTH_FITS}, got {fit!r}")
    v, h, w, _ = g.shape
    neighbours = _surface_neighbours(g, _footprint(_neighbour_distances(g)), factor, radius)
    out = g.copy()
    if fit == "affine":
        gram = np.zeros((v, h, w, 3, 3))  # sum over the neighbours of u u^T, u = (1, dx, dy)
        moment = np.zeros((v, h, w, 3, 3))  # sum of u x^T, x the neighbour relative to p
        for (dy, dx), other, near in neighbours:
            u = np.array([1.0, dx, dy])
            gram += near[..., None, None] * np.outer(u, u)
            moment += u[:, None] * np.where(near[..., None], other, 0.0)[..., None, :]
        # det of the pixel offsets' Gram matrix: 0 when they lie on one line (or are < 3).
        ok = valid & (np.linalg.det(gram) > 0.5)
        # One solve for the fit (rows c, a, b) and, through the extra right-hand side e0,
        # (G^-1)_00: the variance of c in units of one pixel's noise variance (see the docstring).
        e0 = np.broadcast_to(np.array([1.0, 0.0, 0.0])[:, None], (int(ok.sum()), 3, 1))
        solved = np.linalg.solve(gram[ok], np.concatenate([moment[ok], e0], axis=-1))
        use = solved[:, 0, 3] <= AFFINE_MAX_VARIANCE
        ok[ok] = use
        out[ok] = g[ok] + solved[use, 0, :3]
        return out[0] if single else out
    count = np.zeros((v, h, w))
    total = np.zeros((v, h, w, 3))
    outer = np.zeros((v, h, w, 3, 3))
    for _, other, near in neighbours:
        other = np.where(near[..., None], other, 0.0)
        count += near
        total += other
        outer += other[..., :, None] * other[..., None, :]
    ok = valid & (count >= 3)
    n = count[ok][:, None]
    mean = total[ok] / n
    cov = outer[ok] / n[..., None] - mean[:, :, None] * mean[:, None, :]
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]  # smallest eigenvalue's vector
    offset = (mean * normal).sum(-1)  # p's signed distance below the plane (p is the origin here)
    out[ok] = g[ok] + offset[:, None] * normal
    return out[0] if single else out
