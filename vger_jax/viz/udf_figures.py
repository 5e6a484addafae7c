"""Figures of a fitted UDF: field slices with the points overlaid, and the loss curve."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from vger_jax.storage import atomic_write_bytes
from vger_jax.viz.figures import figure_png

_AXES = {"xy": (0, 1, 2), "xz": (0, 2, 1), "yz": (1, 2, 0)}
FIT_FIGURE_DPI = 110


def field_slice(
    field,
    points: np.ndarray,
    plane: str = "xy",
    resolution: int = 128,
    offset: float | None = None,
    margin: float = 0.1,
):
    """Evaluates ``field`` on a grid in an axis-aligned plane through the cloud.

    Returns (values (R, R), extent (u0, u1, v0, v1), (u-axis, v-axis, normal axis), offset).
    ``offset`` is the plane's coordinate along its normal (default: the cloud's median).
    """
    iu, iv, iw = _AXES[plane]
    lo, hi = points.min(0), points.max(0)
    pad = margin * float(np.max(hi - lo))
    lo, hi = lo - pad, hi + pad
    offset = float(np.median(points[:, iw])) if offset is None else float(offset)
    u = np.linspace(lo[iu], hi[iu], resolution)
    v = np.linspace(lo[iv], hi[iv], resolution)
    uu, vv = np.meshgrid(u, v)
    grid = np.zeros((resolution, resolution, 3), np.float32)
    grid[..., iu], grid[..., iv], grid[..., iw] = uu, vv, offset
    values = np.asarray(field(jnp.asarray(grid)))
    return values, (u[0], u[-1], v[0], v[-1]), (iu, iv, iw), offset


# How the safety report's offending queries are drawn on the slices.
SAFETY_MARKER_STYLE = {
    "false": dict(marker="x", c="magenta", s=18, label="false obstacles (f < d/2)"),
    "missed": dict(marker="+", c="orange", s=22, label="missed obstacles (f > d + margin)"),
}


def fit_figure(
    field,
    points: np.ndarray,
    history: np.ndarray | None,
    title: str = "UDF fit",
    slab: float | None = None,
    markers: dict[str, np.ndarray] | None = None,
):
    """Three field slices (xy, xz, yz) with the points within ``slab`` of each, plus the loss
    curve (``history`` (steps, 4): total, L_fit, L_surf, L_eik); a matplotlib Figure.

    ``markers`` ({"false": (K, 3), "missed": (M, 3)} world points, ``udf.safety_markers``):
    the safety report's false- and missed-obstacle queries, every one projected onto each
    slice (they lie anywhere in the box, rarely on a slice's plane)."""
    from matplotlib.figure import Figure

    points = np.asarray(points)
    extent_size = float(np.max(points.max(0) - points.min(0)))
    slab = 0.02 * extent_size if slab is None else slab
    ncols = 4 if history is not None else 3
    fig = Figure(figsize=(4.2 * ncols, 4.0), layout="constrained")
    axes = fig.subplots(1, ncols)
    names = "xyz"
    for ax, plane in zip(axes, ("xy", "xz", "yz")):
        values, ext, (iu, iv, iw), offset = field_slice(field, points, plane)
        im = ax.imshow(values, origin="lower", extent=ext, cmap="viridis", aspect="equal")
        ax.contour(values, levels=8, origin="lower", extent=ext, colors="white", linewidths=0.5, alpha=0.6)
        near = np.abs(points[:, iw] - offset) < slab
        ax.scatter(points[near, iu], points[near, iv], s=1.5, c="red", label=f"points within ±{slab:.3g}")
        for kind, style in SAFETY_MARKER_STYLE.items():
            marks = np.asarray((markers or {}).get(kind, np.zeros((0, 3)))).reshape(-1, 3)
            if len(marks):
                ax.scatter(
                    marks[:, iu],
                    marks[:, iv],
                    linewidths=0.8,
                    **{**style, "label": f"{style['label']}: {len(marks)}, projected"},
                )
        ax.set_xlabel(names[iu])
        ax.set_ylabel(names[iv])
        ax.set_title(f"f on {plane} at {names[iw]} = {offset:.3g}")
        fig.colorbar(im, ax=ax, shrink=0.8, label="distance")
    axes[0].legend(loc="upper right", fontsize=7, markerscale=4)
    if history is not None:
        ax = axes[-1]
        steps = np.arange(1, len(history) + 1)
        for col, name in enumerate(("total", "L_fit", "L_surf", "L_eik")):
            ax.plot(steps, history[:, col], label=name, lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_title("loss")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def plot_fit(
    field,
    points: np.ndarray,
    history: np.ndarray | None,
    path: str | Path,
    title: str = "UDF fit",
    slab: float | None = None,
) -> Path:
    """``fit_figure`` written as a PNG at ``path`` (atomically)."""
    return atomic_write_bytes(path, figure_png(fit_figure(field, points, history, title, slab), dpi=FIT_FIGURE_DPI))
