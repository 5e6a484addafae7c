"""Figures of a motion policy: trajectories over the cloud and a field slice; the base flow
next to the metric-modulated flow on a slice (the paper's Fig. 5).

Figures are built with ``matplotlib.figure.Figure`` and the Agg canvas directly (no pyplot
state, no display needed); ``vger_jax.viz.figures.figure_png`` turns one into PNG bytes, so a
command can render everything before it writes anything.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.viz.figures import figure_png  # noqa: F401  (re-exported: its old home)

_PLANES = {"xy": (0, 1, 2), "xz": (0, 2, 1), "yz": (1, 2, 0)}


def _bounds(*arrays: np.ndarray | None, margin: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    stacked = np.concatenate([np.asarray(a, np.float64).reshape(-1, 3) for a in arrays if a is not None and np.size(a)])
    stacked = stacked[np.all(np.isfinite(stacked), axis=-1)]
    lo, hi = stacked.min(0), stacked.max(0)
    pad = margin * max(float(np.max(hi - lo)), 1e-3)
    return lo - pad, hi + pad


def slice_grid(lo, hi, plane: str, offset: float, resolution: int) -> tuple[np.ndarray, tuple[int, int, int], tuple]:
    """Points (R, R, 3) on an axis-aligned plane; returns (grid, (iu, iv, iw), extent)."""
    iu, iv, iw = _PLANES[plane]
    u = np.linspace(lo[iu], hi[iu], resolution)
    v = np.linspace(lo[iv], hi[iv], resolution)
    uu, vv = np.meshgrid(u, v)
    grid = np.zeros((resolution, resolution, 3), np.float32)
    grid[..., iu], grid[..., iv], grid[..., iw] = uu, vv, offset
    return grid, (iu, iv, iw), (u[0], u[-1], v[0], v[-1])


def _evaluate(obj: Any, grid: np.ndarray, signed: bool = False) -> np.ndarray:
    """obj(grid) (or obj.signed(grid)) for a pytree callable, jitted with obj as an argument."""
    return np.asarray(_call_jit(obj, jnp.asarray(grid), signed))


def _call(obj, x, signed):
    return obj.signed(x) if signed else obj(x)


def _call_jit(obj, x, signed):
    return jax.jit(_call, static_argnums=2)(obj, x, signed)


def _obstacle_mask(field: Any, grid: np.ndarray, values: np.ndarray, surface_band: float) -> np.ndarray:
    """Where the slice is inside a solid (signed fields) or within ``surface_band`` of a
    surface (unsigned fields, e.g. a UDF, which have no inside)."""
    if hasattr(field, "signed"):
        return _evaluate(field, grid, signed=True) <= 0.0
    return values <= surface_band


def rollout_figure(
    trajectories: np.ndarray,
    field: Any,
    *,
    goal: np.ndarray,
    points: np.ndarray | None = None,
    plane: str = "xy",
    offset: float | None = None,
    resolution: int = 160,
    max_points: int = 4000,
    title: str = "Rollouts",
):
    """Left: trajectories (B, T+1, 3) in 3-D over the point cloud (N, 3) if given. Right:
    the field on an axis-aligned slice (``plane`` "xy" / "xz" / "yz" at coordinate
    ``offset`` along its normal; default: the goal's) with the trajectories projected."""
    from matplotlib.figure import Figure

    trajectories = np.asarray(trajectories, np.float64).reshape(-1, np.shape(trajectories)[-2], 3)
    goal = np.asarray(goal, np.float64)
    lo, hi = _bounds(points, trajectories, goal[None])
    iu, iv, iw = _PLANES[plane]
    offset = float(goal[iw]) if offset is None else float(offset)
    grid, _, extent = slice_grid(lo, hi, plane, offset, resolution)
    values = _evaluate(field, grid)

    fig = Figure(figsize=(12, 5.2), constrained_layout=True)
    fig.suptitle(title)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    if points is not None and len(points):
        pts = np.asarray(points)
        if len(pts) > max_points:
            pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
        ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, c="0.55", alpha=0.35, depthshade=False)  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
    colors = _colors(len(trajectories))
    for traj, color in zip(trajectories, colors):
        ax3.plot(traj[:, 0], traj[:, 1], traj[:, 2], color=color, lw=1.2)
        ax3.scatter(*traj[0], color=color, s=12)
    ax3.scatter(*goal, marker="*", s=160, color="red", edgecolor="k", zorder=5)
    ax3.set_xlabel("x"), ax3.set_ylabel("y"), ax3.set_zlabel("z")
    ax3.set_box_aspect(np.maximum(hi - lo, 1e-3))  # true proportions
    ax3.set_title("trajectories over the cloud" if points is not None else "trajectories")

    ax = fig.add_subplot(1, 2, 2)
    im = ax.imshow(values, origin="lower", extent=extent, cmap="viridis", aspect="equal")
    fig.colorbar(im, ax=ax, shrink=0.85, label="distance field")
    solid = _obstacle_mask(field, grid, values, 0.02 * float(np.max(hi - lo)))
    if solid.any() and not solid.all():
        ax.contour(solid.astype(float), levels=[0.5], origin="lower", extent=extent, colors="white", linewidths=1.0)
    for traj, color in zip(trajectories, colors):
        ax.plot(traj[:, iu], traj[:, iv], color=color, lw=1.0)
        ax.plot(traj[0, iu], traj[0, iv], "o", color=color, ms=3)
    ax.plot(goal[iu], goal[iv], "*", color="red", mec="k", ms=14)
    names = "xyz"
    ax.set_xlabel(names[iu]), ax.set_ylabel(names[iv])
    ax.set_xlim(extent[0], extent[1]), ax.set_ylim(extent[2], extent[3])
    ax.set_title(f"field slice {names[iw]} = {offset:.3g} (trajectories projected)")
    return fig


def vector_field_figure(
    policy: Any,
    *,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
    plane: str = "xy",
    offset: float | None = None,
    resolution: int = 41,
    surface_band: float | None = None,
    title: str = "Base flow vs metric-modulated flow",
):
    """The base DS g_base (left) and the policy G^-1 g_base (right) on an axis-aligned slice,
    as streamlines of their in-plane components coloured by speed, with the obstacle
    (inside a signed field, or within ``surface_band`` of an unsigned one) in black."""
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure

    goal = np.asarray(policy.goal, np.float64)
    if lo is None or hi is None:
        lo, hi = goal - 1.0, goal + 1.0
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    iu, iv, iw = _PLANES[plane]
    offset = float(goal[iw]) if offset is None else float(offset)
    grid, _, extent = slice_grid(lo, hi, plane, offset, resolution)
    fine, _, _ = slice_grid(lo, hi, plane, offset, 4 * resolution)
    values = _evaluate(policy.field, fine)
    band = 0.02 * float(np.max(hi - lo)) if surface_band is None else surface_band
    solid = _obstacle_mask(policy.field, fine, values, band).astype(float)
    flows = {
        "base DS  $g_{base}(x)$": _evaluate(policy.base, grid),
        "modulated  $G(x)^{-1} g_{base}(x)$": _evaluate(policy, grid),
    }
    u_axis = np.linspace(extent[0], extent[1], resolution)
    v_axis = np.linspace(extent[2], extent[3], resolution)

    fig = Figure(figsize=(11, 5.2), constrained_layout=True)
    fig.suptitle(title)
    names = "xyz"
    for i, (name, vel) in enumerate(flows.items()):
        ax = fig.add_subplot(1, 2, i + 1)
        vel = np.nan_to_num(vel)
        speed = np.linalg.norm(vel, axis=-1)
        ax.streamplot(
            u_axis,
            v_axis,
            vel[..., iu],
            vel[..., iv],
            color=speed,
            cmap="viridis",
            density=1.0,
            linewidth=0.9,
            arrowsize=0.8,
        )
        ax.imshow(
            np.ma.masked_where(solid < 0.5, solid),
            origin="lower",
            extent=extent,
            cmap=ListedColormap(["black"]),
            aspect="equal",
            zorder=3,
        )
        ax.plot(goal[iu], goal[iv], "*", color="red", mec="k", ms=14, zorder=4)
        ax.set_xlim(extent[0], extent[1]), ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel(names[iu]), ax.set_ylabel(names[iv])
        ax.set_title(f"{name}, {names[iw]} = {offset:.3g}")
    return fig


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["plasma"]
    return [cmap(0.1 + 0.8 * i / max(n - 1, 1)) for i in range(n)]
