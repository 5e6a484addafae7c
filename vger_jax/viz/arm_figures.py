"""Figures of an arm rollout: the arm in the scene along its path, link clearance over time,
joint positions against their limits.

Drawn with ``matplotlib.figure.Figure`` and the Agg canvas (no pyplot state, no display);
``vger_jax.viz.figures.figure_png`` turns a figure into PNG bytes. The arm is drawn
from arrays only: its skeleton (body origins, ``vger_jax.arm.kinematics.link_positions``)
and its collision spheres (centres and radii), so no renderer or display is needed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np


def surface_samples(
    field: Any, lo, hi, *, resolution: int = 48, band: float | None = None, max_points: int = 4000
) -> np.ndarray:
    """Points (N, 3) within ``band`` of an analytic field's surface inside the box [lo, hi],
    for drawing exact obstacles the way a point cloud is drawn. Uses ``field.signed`` when
    present (only the outer surface), else the unsigned field. band: default one grid cell."""
    from vger_jax.arm.metrics import clearance_values  # the arm stage imports MuJoCo: only when drawn

    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    axes = [np.linspace(lo[i], hi[i], resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = np.asarray(clearance_values(field, jnp.asarray(grid, jnp.float32)))
    band = float(np.max(hi - lo)) / resolution if band is None else band
    near = grid[np.abs(values) <= band]
    if len(near) > max_points:
        near = near[np.random.default_rng(0).choice(len(near), max_points, replace=False)]
    return near


def _sphere_marker_sizes(ax, radius: np.ndarray, span: float) -> np.ndarray:
    """Scatter marker areas (points^2) that show spheres of ``radius`` (m) roughly to scale
    in a 3-D axes spanning ``span`` m (scatter sizes are in screen units, not data units)."""
    # A 3-D axes shows its box at roughly a fifth of a three-panel figure's width.
    width_points = ax.get_figure().get_size_inches()[0] * 72 * 0.2
    return (2.0 * radius / span * width_points) ** 2


def arm_path_figure(
    link_paths: np.ndarray,
    sphere_paths: np.ndarray,
    sphere_radius: np.ndarray,
    ee_path: np.ndarray,
    *,
    goal: np.ndarray,
    joints: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    dt: float,
    clearance: np.ndarray | None = None,
    task_path: np.ndarray | None = None,
    obstacle_points: np.ndarray | None = None,
    comparison: Mapping[str, np.ndarray] | None = None,
    snapshots: int = 6,
    joint_names: Sequence[str] | None = None,
    title: str = "Arm rollout",
):
    """A three-panel figure for one rollout.

    Left (3-D): obstacle points (N, 3), the arm's skeleton at ``snapshots`` instants
    (link_paths (T+1, L, 3), light to dark over time), its collision spheres at the last
    instant (sphere_paths (T+1, S, 3), sphere_radius (S,)), the end-effector path
    ee_path (T+1, 3), the policy's task-space trajectory task_path (T+1, 3) dashed, the
    goal (3,). Middle: clearance (T+1, S) m of every sphere over time (its minimum over the
    spheres bold), with ``comparison["clearance"]`` (T+1, S) of another controller for
    reference (e.g. end-effector-only), whose ``comparison["ee_path"]`` is drawn on the left
    too; ``comparison["label"]`` names it. Right: joints (T+1, n) rad scaled to their
    limits, 0 = q_lower, 1 = q_upper.
    """
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    link_paths = np.asarray(link_paths, np.float64)
    sphere_paths = np.asarray(sphere_paths, np.float64)
    ee_path = np.asarray(ee_path, np.float64)
    goal = np.asarray(goal, np.float64)
    joints = np.asarray(joints, np.float64)
    steps = len(ee_path) - 1
    time = np.arange(steps + 1) * dt

    fig = Figure(figsize=(16, 5.4), constrained_layout=True)
    fig.suptitle(title)
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    extent_points = [link_paths.reshape(-1, 3), ee_path, goal[None]]
    if task_path is not None:
        extent_points.append(np.asarray(task_path, np.float64))
    stacked = np.concatenate(extent_points)
    lo, hi = stacked.min(0), stacked.max(0)
    pad = 0.1 * max(float(np.max(hi - lo)), 1e-3)
    lo, hi = lo - pad, hi + pad
    if obstacle_points is not None and len(obstacle_points):
        pts = np.asarray(obstacle_points, np.float64)
        inside = np.all((pts >= lo) & (pts <= hi), axis=-1)
        pts = pts[inside]
        if len(pts) > 4000:
            pts = pts[np.random.default_rng(0).choice(len(pts), 4000, replace=False)]
        ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, c="0.5", alpha=0.3, depthshade=False)  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
    cmap = colormaps["Blues"]
    instants = np.unique(np.linspace(0, steps, max(snapshots, 2)).round().astype(int))
    for rank, t in enumerate(instants):
        color = cmap(0.3 + 0.7 * rank / max(len(instants) - 1, 1))
        skeleton = link_paths[t]
        ax3.plot(skeleton[:, 0], skeleton[:, 1], skeleton[:, 2], "-o", color=color, lw=2.5, ms=3)
    span = float(np.max(hi - lo))
    last = sphere_paths[-1]
    ax3.scatter(
        last[:, 0],
        last[:, 1],
        last[:, 2],
        s=_sphere_marker_sizes(ax3, np.asarray(sphere_radius), span),  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
        color="tab:orange",
        alpha=0.25,
        edgecolor="tab:orange",
        depthshade=False,
    )
    ax3.plot(ee_path[:, 0], ee_path[:, 1], ee_path[:, 2], color="tab:green", lw=1.6, label="end effector")
    if task_path is not None:
        task_path = np.asarray(task_path, np.float64)
        ax3.plot(task_path[:, 0], task_path[:, 1], task_path[:, 2], "--", color="k", lw=1.0, label="task-space policy")
    if comparison is not None and "ee_path" in comparison:
        other = np.asarray(comparison["ee_path"], np.float64)
        ax3.plot(
            other[:, 0],
            other[:, 1],
            other[:, 2],
            ":",
            color="tab:red",
            lw=1.4,
            label=f"end effector ({comparison.get('label', 'comparison')})",
        )
    ax3.scatter(*goal, marker="*", s=160, color="red", edgecolor="k", zorder=5)
    ax3.set_xlim(lo[0], hi[0]), ax3.set_ylim(lo[1], hi[1]), ax3.set_zlim(lo[2], hi[2])
    ax3.set_box_aspect(np.maximum(hi - lo, 1e-3))
    ax3.set_xlabel("x (m)"), ax3.set_ylabel("y (m)"), ax3.set_zlabel("z (m)")
    ax3.legend(loc="upper left", fontsize=7)
    ax3.set_title("arm along its path\n(skeleton light to dark, spheres at the end)", fontsize=10)

    ax = fig.add_subplot(1, 3, 2)
    if clearance is not None:
        clearance = np.asarray(clearance, np.float64)
        ax.plot(time, clearance, color="tab:blue", lw=0.6, alpha=0.35)
        ax.plot(time, clearance.min(-1), color="tab:blue", lw=2.0, label="this controller (min over spheres)")
        if comparison is not None and "clearance" in comparison:
            other = np.asarray(comparison["clearance"], np.float64)
            ax.plot(
                np.arange(len(other)) * dt,
                other.min(-1),
                color="tab:red",
                lw=1.6,
                label=f"{comparison.get('label', 'comparison')} (min over spheres)",
            )
        ax.axhline(0.0, color="k", lw=0.8)
        ax.legend(fontsize=7)
    ax.set_xlabel("time (s)"), ax.set_ylabel("sphere clearance (m)")
    ax.set_title("link clearance vs the geometry (< 0: penetration)")

    ax = fig.add_subplot(1, 3, 3)
    lower, upper = np.asarray(q_lower, np.float64), np.asarray(q_upper, np.float64)
    scaled = (joints - lower) / (upper - lower)
    names = joint_names or [f"q{j + 1}" for j in range(joints.shape[-1])]
    for j in range(joints.shape[-1]):
        ax.plot(time, scaled[:, j], lw=1.2, label=names[j])
    ax.axhline(0.0, color="k", lw=0.8), ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time (s)"), ax.set_ylabel("(q - q_lower) / (q_upper - q_lower)")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("joints within their limits")
    return fig


__all__ = ["arm_path_figure", "surface_samples"]
