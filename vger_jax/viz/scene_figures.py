"""Figures of the synthetic benchmark: input view, sampled frames, clouds, trajectories.

Every function returns a ``matplotlib.figure.Figure`` built without pyplot (no global state,
no display needed); ``save_figure`` writes it as a PNG atomically. Titles say "synthetic"
so a figure cut out of a report still says what it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from vger_jax.storage import atomic_write_bytes
from vger_jax.viz.figures import figure_png

SYNTHETIC_NOTE = "synthetic scene"
_TRAJECTORY_COLORS = (
    "tab:red",
    "tab:blue",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
)


def save_figure(fig: Figure, path: str | Path, dpi: int = 100) -> Path:
    """Writes ``fig`` as a PNG at ``path`` (atomic: temporary file, then rename)."""
    return atomic_write_bytes(path, figure_png(fig, dpi=dpi, tight=True))


def input_view_figure(image: np.ndarray, title: str, note: str = SYNTHETIC_NOTE) -> Figure:
    """The single input photo (H, W, 3) uint8; ``note`` says where it came from."""
    h, w = image.shape[:2]
    fig = Figure(figsize=(4.0, 4.0 * h / w + 0.4))
    ax = fig.add_subplot()
    ax.imshow(image)
    ax.set_title(f"{title}\n(input view, {note})", fontsize=9)
    ax.axis("off")
    return fig


def frames_figure(
    frames: np.ndarray,
    frame_numbers: Sequence[int] | np.ndarray,
    title: str,
    columns: int = 5,
    note: str = f"{SYNTHETIC_NOTE}: rendered frames",
    highlight: Sequence[int] = (),
) -> Figure:
    """A grid of video frames (K, H, W, 3) uint8, each labelled with its frame number; frames
    whose number is in ``highlight`` get a red border (e.g. the K given to the reconstructor)."""
    k = len(frames)
    columns = min(columns, k)
    rows = int(np.ceil(k / columns))
    h, w = frames.shape[1:3]
    fig = Figure(figsize=(2.4 * columns, 2.4 * rows * h / w + 0.6))
    for i in range(rows * columns):
        ax = fig.add_subplot(rows, columns, i + 1)
        ax.axis("off")
        if i < k:
            ax.imshow(frames[i])
            picked = int(frame_numbers[i]) in set(map(int, highlight))
            ax.set_title(
                f"frame {int(frame_numbers[i])}" + (" *" if picked else ""),
                fontsize=8,
                color="tab:red" if picked else "black",
            )
            if picked:
                ax.axis("on")
                ax.set_xticks([])
                ax.set_yticks([])
                for spine in ax.spines.values():
                    spine.set_edgecolor("tab:red")
                    spine.set_linewidth(2.0)
    fig.suptitle(f"{title} ({note})", fontsize=10)
    return fig


def side_azimuth(view_direction: np.ndarray) -> float:
    """matplotlib azimuth (degrees) of a viewer looking at right angles to ``view_direction``
    (3,): camera-ray artefacts (the frustum tails of a single view) show best from the side."""
    return float(np.degrees(np.arctan2(view_direction[1], view_direction[0])) + 90.0)


def _subsample(points: np.ndarray, colors, max_points: int, rng: np.random.Generator):
    if len(points) > max_points:
        idx = rng.choice(len(points), max_points, replace=False)
        points = points[idx]
        colors = None if colors is None else colors[idx]
    return points, colors


def _set_box(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-6))
    ax.tick_params(labelsize=6)


def clouds_figure(
    clouds: Mapping[str, tuple[np.ndarray, np.ndarray | None]],
    bounds: tuple[np.ndarray, np.ndarray],
    title: str,
    *,
    elevation: float = 12.0,
    azimuth: float = -60.0,
    max_points: int = 12_000,
    seed: int = 0,
    note: str = SYNTHETIC_NOTE,
) -> Figure:
    """Point clouds side by side: label -> (points (M, 3), colors (M, 3) uint8 or None),
    all drawn in the same box ``bounds`` = (lo (3,), hi (3,)) and from the same viewpoint."""
    rng = np.random.default_rng(seed)
    n = len(clouds)
    fig = Figure(figsize=(4.2 * n, 4.4))
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    for i, (label, (points, colors)) in enumerate(clouds.items()):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        pts, col = _subsample(np.asarray(points), colors, max_points, rng)
        c = "0.3" if col is None else np.asarray(col, np.float64) / 255.0
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=c, s=0.4, depthshade=False, linewidths=0)  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
        ax.view_init(elev=elevation, azim=azimuth)
        _set_box(ax, lo, hi)
        ax.set_title(f"{label}\n{len(points)} points", fontsize=8)
    fig.suptitle(f"{title} ({note})", fontsize=10)
    return fig


def trajectories_figure(
    panels: Mapping[str, tuple[np.ndarray, np.ndarray]],
    exact: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    title: str,
    *,
    elevation: float = 20.0,
    azimuth: float = -60.0,
    max_points: int = 6000,
    seed: int = 0,
) -> Figure:
    """One panel per structure: label -> (cloud points (M, 3), trajectories (B, T, 3)) drawn
    over the cloud, the exact-geometry trajectories (B, T, 3) dashed, starts (B, 3) as
    red dots and goals (B, 3) as green ones. All in one frame (e.g. metres)."""
    rng = np.random.default_rng(seed)
    n = len(panels)
    fig = Figure(figsize=(4.4 * n, 4.6))
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    for i, (label, (points, trajectories)) in enumerate(panels.items()):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        pts, _ = _subsample(np.asarray(points), None, max_points, rng)
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c="0.55", s=0.3, alpha=0.35, depthshade=False, linewidths=0)  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
        for b in range(len(trajectories)):
            color = _TRAJECTORY_COLORS[b % len(_TRAJECTORY_COLORS)]
            ax.plot(*np.asarray(exact[b]).T, color="k", lw=0.8, ls="--")
            ax.plot(*np.asarray(trajectories[b]).T, color=color, lw=1.6)
        ax.scatter(*np.asarray(starts).T, c="red", s=12, depthshade=False)
        ax.scatter(*np.asarray(goals).T, c="green", s=30, marker="*", depthshade=False)
        ax.view_init(elev=elevation, azim=azimuth)
        _set_box(ax, lo, hi)
        ax.set_title(f"{label}\n(dashed: exact geometry)", fontsize=8)
    fig.suptitle(f"{title} ({SYNTHETIC_NOTE})", fontsize=10)
    return fig


def ablation_figure(ks: Sequence[int], rows: Mapping[str, Sequence[float]], title: str, ylabel: str) -> Figure:
    """Lines of a metric against the number of fused frames K: label -> values (len(ks),)."""
    fig = Figure(figsize=(5.0, 3.6))
    ax = fig.add_subplot()
    for label, values in rows.items():
        ax.plot(ks, values, marker="o", label=label)
    ax.set_xlabel("frames fused, K")
    ax.set_ylabel(ylabel)
    ax.set_xticks(list(ks))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title} ({SYNTHETIC_NOTE})", fontsize=10)
    return fig
