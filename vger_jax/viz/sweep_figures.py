"""Figures of a sweep: a heatmap for a grid that varies two settings, lines otherwise.

Figures are ``matplotlib.figure.Figure`` objects built without pyplot; ``plot_heatmap`` and
``plot_lines`` draw onto any Axes (a notebook's pyplot axes included).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from vger_jax.sweep.grid import varying_axes
from vger_jax.sweep.table import METRIC_LABELS, SweepResult


def _is_numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _log_scale(values: Sequence[Any]) -> bool:
    return _is_numeric(values) and all(v > 0 for v in values) and max(values) / min(values) >= 10


def _tick(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def plot_heatmap(
    ax,
    result: SweepResult,
    metric: str,
    x: str | None = None,
    y: str | None = None,
    cmap: str = "viridis",
    annotate: bool = True,
):
    """Heatmap of the seed-mean ``metric`` over grid names ``x`` (columns) and ``y`` (rows)
    (default: the two varying names). Cells where every seed failed are grey with "failed".
    Returns the image (for a colour bar)."""
    axes = varying_axes(result.grid)
    if x is None or y is None:
        if len(axes) != 2:
            raise ValueError(f"a heatmap needs two varying grid settings, the grid varies {axes}")
        y, x = axes if y is None and x is None else (y or axes[0], x or axes[1])
    arr = result.mean_array(metric, [y, x])
    masked = np.ma.masked_invalid(arr)
    import matplotlib

    colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.8")
    limits = dict(vmin=0.0, vmax=1.0) if metric.endswith("_rate") else {}  # rates on one fixed scale
    image = ax.imshow(masked, cmap=colormap, origin="lower", aspect="auto", **limits)
    ax.set_xticks(range(len(result.grid[x])), [_tick(v) for v in result.grid[x]])
    ax.set_yticks(range(len(result.grid[y])), [_tick(v) for v in result.grid[y]])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    if annotate:
        lo, hi = image.get_clim()
        mid = 0.5 * (lo + hi)
        for (i, j), v in np.ndenumerate(arr):
            text = "failed" if not np.isfinite(v) else f"{v:.3g}"
            color = "black" if not np.isfinite(v) or v > mid else "white"
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=color)
    return image


def plot_lines(ax, result: SweepResult, metric: str, x: str | None = None, max_lines: int = 10) -> None:
    """The seed-mean ``metric`` (± std over seeds) against grid name ``x`` (default: the first
    varying one), one line per combination of the other varying names (at most ``max_lines``).
    With no varying name, the metric of every run against its seed."""
    axes = varying_axes(result.grid)
    ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    if not axes:
        rows = [r for r in result.rows() if r[metric] is not None]
        ax.plot([r["seed"] for r in rows], [r[metric] for r in rows], "o")
        ax.set_xlabel("seed")
        return
    x = x or axes[0]
    others = [a for a in axes if a != x]
    xs = result.grid[x]
    positions = list(xs) if _is_numeric(xs) else list(range(len(xs)))
    summary = result.summary()
    combos = list(itertools.product(*(result.grid[o] for o in others)))
    for combo in combos[:max_lines]:
        label = ", ".join(f"{o}={_tick(v)}" for o, v in zip(others, combo)) or None
        mean, std = [], []
        for v in xs:
            row = next(r for r in summary if r[x] == v and all(r[o] == c for o, c in zip(others, combo)))
            m, s = row[f"{metric}_mean"], row[f"{metric}_std"]
            mean.append(np.nan if m is None else m)
            std.append(np.nan if s is None else s)
        ax.errorbar(positions, mean, yerr=std, marker="o", capsize=3, label=label)
    if len(combos) > max_lines:
        ax.text(0.01, 0.01, f"first {max_lines} of {len(combos)} lines", transform=ax.transAxes, fontsize=7)
    if not _is_numeric(xs):
        ax.set_xticks(positions, [_tick(v) for v in xs])
    elif _log_scale(xs):
        ax.set_xscale("log")
    ax.set_xlabel(x)
    if others:
        ax.legend(fontsize=7)


def sweep_figure(result: SweepResult, metrics: Sequence[str] | None = None, title: str | None = None):
    """A figure with one panel per metric: heatmaps for a grid that varies two settings,
    lines otherwise. Failed grid points are marked (grey "failed" cells, gaps in lines)."""
    from matplotlib.figure import Figure

    metrics = list(metrics or result.metric_names)
    heat = len(varying_axes(result.grid)) == 2
    cols = len(metrics) if len(metrics) <= 3 else (2 if len(metrics) == 4 else 3)
    rows = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.6 * rows), layout="constrained")
    for k, metric in enumerate(metrics):
        ax = fig.add_subplot(rows, cols, k + 1)
        if heat:
            image = plot_heatmap(ax, result, metric)
            fig.colorbar(image, ax=ax, shrink=0.85)
        else:
            plot_lines(ax, result, metric)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


__all__ = ["plot_heatmap", "plot_lines", "sweep_figure"]
