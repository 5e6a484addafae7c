"""``vger rollout``: a trained UDF folder and a goal in, trajectories + metrics + figures out.

read ``load_rollout_field`` -> compute ``choose_starts`` and ``compute_rollouts``
(``vger_jax.policy``, a ``RolloutOutcome``) -> render ``render_rollout_figures`` -> write
``write_rollout_folder``; ``rollout_command`` chains them under the run-folder lock.
Everything is computed and rendered in memory first; only then are the files written, each
atomically (``vger_jax.storage``). An error anywhere before that leaves ``out`` untouched.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from vger_jax import layout
from vger_jax.cloud import PointCloud, load_cloud, seen_space
from vger_jax.policy.evaluation import (
    DEFAULT_GOAL_TOLERANCE,
    DEFAULT_MIN_START_CLEARANCE,
    DEFAULT_ROBOT_RADIUS,
    START_GOAL_DISTANCE_TOLERANCES,
    RolloutOutcome,
    compute_rollouts,
)
from vger_jax.policy.guidance import GuidanceConfig
from vger_jax.policy.starts import sample_starts, start_box
from vger_jax.progress import progress_bar
from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json, run_folder_lock
from vger_jax.udf.model import load_udf_and_points
from vger_jax.uncertainty import UncertaintyConfig, load_point_uncertainty, uncertainty_aware_field
from vger_jax.viz import policy_figures
from vger_jax.viz.figures import figure_png

TRAJECTORIES_FILE = layout.TRAJECTORIES_FILE
METRICS_FILE = layout.ROLLOUT_METRICS_FILE
ROLLOUT_FIGURE = layout.ROLLOUT_FIGURE_FILE
VECTOR_FIELD_FIGURE = layout.VECTOR_FIELD_FIGURE_FILE
# Where random starts are drawn: "seen" (the free space an organised one-view scan saw, when
# --cloud is one; else the box) or "box" (anywhere in the box, clear of the surface).
STARTS_IN_CHOICES = ("seen", "box")
# The figures' box: the start box and the trajectories, grown by this share of its largest side.
FIGURE_PAD = 0.1


def _load_udf(udf_dir: Path):
    """(field, training points or None) of a ``vger fit`` folder."""
    return load_udf_and_points(udf_dir)


def load_rollout_field(
    udf_dir, *, uncertainty_radius: float = 0.0, uncertainty_dir=None
) -> tuple[Any, np.ndarray | None]:
    """The field the policy avoids and the UDF's training points (or None), from a ``vger fit``
    folder. ``uncertainty_radius`` r > 0 gives f − r·u(x), u from ``point_uncertainty.npz`` in
    ``uncertainty_dir`` (default ``udf_dir``)."""
    field, points = _load_udf(Path(udf_dir))
    if uncertainty_radius:
        u_points, u, _ = load_point_uncertainty(uncertainty_dir or udf_dir)
        field = uncertainty_aware_field(
            field, u_points, u, UncertaintyConfig(radius=float(uncertainty_radius)), scale=float(field.scale)
        )
    return field, points


def choose_starts(
    field,
    points,
    goal,
    *,
    start=None,
    random_starts: int | None = None,
    seed: int = 0,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    min_start_clearance: float = DEFAULT_MIN_START_CLEARANCE,
    seen=None,
) -> tuple[np.ndarray, str]:
    """(starts (B, 3), how they were chosen): ``start`` ((3,) or (B, 3)) as given, or
    ``random_starts`` N in ``start_box(points, goal)`` clear of the surface and the goal, and,
    with ``seen`` (a ``vger_jax.cloud.SeenSpace``), only in the free space the scan saw."""
    if (start is None) == (random_starts is None):
        raise ValueError("give exactly one of start or random_starts")
    if start is not None:
        return np.atleast_2d(np.asarray(start, np.float64)), "given"
    assert random_starts is not None  # exactly one of the two, checked above
    lo, hi = start_box(points, goal)
    starts = sample_starts(
        field,
        int(random_starts),
        lo,
        hi,
        goal=goal,
        min_clearance=min_start_clearance,
        min_goal_distance=START_GOAL_DISTANCE_TOLERANCES * goal_tolerance,
        seed=seed,
        keep=None if seen is None else seen.contains,
    )
    where = "" if seen is None else ", in the free space the scan saw"
    return starts, f"random ({random_starts}, seed {seed}{where})"


def rollout_metrics(
    outcome: RolloutOutcome, *, udf_dir, start_source: str, uncertainty_radius: float = 0.0, load_s: float | None = None
) -> dict:
    """The ``rollout_metrics.json`` record: settings, warnings, summary, per trajectory, where it ran."""
    settings = outcome.settings()
    return {
        "udf_dir": str(udf_dir),
        "goal": outcome.goal.tolist(),
        "num_starts": int(len(outcome.starts)),
        "start_source": start_source,
        **{k: settings[k] for k in ("steps", "dt", "integrator", "goal_tolerance", "robot_radius")},
        "uncertainty_radius": float(uncertainty_radius),
        "policy_config": settings["policy_config"],
        "policy": settings["policy"],
        "warnings": list(outcome.warnings),
        "summary": outcome.summary(),
        "per_trajectory": outcome.per_trajectory(),
        "timings_s": {
            "load_and_check": load_s,
            "rollout_incl_compile": outcome.seconds,
            "guidance_grid": outcome.guidance_info.get("grid_build_s"),
            "guidance_map": outcome.guidance_info.get("map_build_s"),
        },
        "device": str(jax.devices()[0]),
        "host": platform.node(),
    }


def render_rollout_figures(outcome: RolloutOutcome, *, points=None, title: str = "Rollouts") -> dict[str, Any]:
    """{file name: Figure}: the trajectories over the cloud with a field slice through the goal
    (``rollout.png``), and the base vs modulated flow on that slice (``vector_field.png``)."""
    lo, hi = start_box(points, outcome.goal)
    traj = outcome.trajectories.reshape(-1, 3)
    figure_lo, figure_hi = np.minimum(lo, traj.min(0)), np.maximum(hi, traj.max(0))
    pad = FIGURE_PAD * float(np.max(figure_hi - figure_lo))
    field = outcome.policy.field
    return {
        ROLLOUT_FIGURE: policy_figures.rollout_figure(
            outcome.trajectories, field, goal=outcome.goal, points=points, title=title
        ),
        VECTOR_FIELD_FIGURE: policy_figures.vector_field_figure(outcome.policy, lo=figure_lo - pad, hi=figure_hi + pad),
    }


def guidance_box(points, goal, starts) -> tuple[np.ndarray, np.ndarray]:
    """The guidance grid's box (world units): ``start_box(points, goal)`` (the cloud and the
    goal) grown to hold every start, then by ``FIGURE_PAD`` of its largest side (the grid's
    border has no answer, so no start may sit on it)."""
    lo, hi = start_box(points, goal)
    starts = np.atleast_2d(np.asarray(starts, np.float64))
    lo, hi = np.minimum(lo, starts.min(0)), np.maximum(hi, starts.max(0))
    pad = FIGURE_PAD * float(np.max(hi - lo))
    return lo - pad, hi + pad


def write_rollout_folder(out, outcome: RolloutOutcome, figures: Mapping[str, Any], metrics: Mapping) -> Path:
    """Writes ``trajectories.npz``, the figures (rendered to PNG first) and
    ``rollout_metrics.json`` (last: it marks a complete run) into ``out``."""
    folder = layout.RolloutFolder(out)
    pngs = {name: figure_png(fig) for name, fig in figures.items()}
    folder.root.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(folder.trajectories, **outcome.arrays())
    for name, png in pngs.items():
        atomic_write_bytes(folder.root / name, png)
    atomic_write_json(folder.metrics, metrics)
    return folder.root


def rollout_command(
    udf_dir,
    goal,
    *,
    out,
    start=None,
    random_starts: int | None = None,
    steps: int = 1000,
    dt: float = 0.01,
    seed: int = 0,
    integrator: str = "rk4",
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    min_start_clearance: float = DEFAULT_MIN_START_CLEARANCE,
    config=None,
    robot_radius: float = DEFAULT_ROBOT_RADIUS,
    uncertainty_radius: float = 0.0,
    uncertainty_dir=None,
    guidance: str = "geodesic",
    guidance_config: GuidanceConfig | None = None,
    cloud=None,
    starts_in: str = "seen",
    progress: bool = True,
) -> dict:
    """Rolls the metric-modulated policy of the UDF in ``udf_dir`` out towards ``goal`` (3,).

    Starts: ``start`` ((3,) or (B, 3)) or ``random_starts`` N, sampled uniformly in the
    bounding box of the training points and the goal, 10% larger (or [-1, 1]^3 without
    points), at least
    ``min_start_clearance`` from the surface. All lengths in the UDF's units, dt in time
    units. Writes into ``out``: trajectories.npz (trajectories (B, T+1, 3), starts, goal,
    reached_step, path_length, min_distance, dt), rollout_metrics.json, rollout.png
    (trajectories over the cloud + a field slice through the goal) and vector_field.png
    (base vs modulated flow on that slice). A trajectory counts as colliding when its
    minimum field value falls below ``robot_radius``.

    ``uncertainty_radius`` r > 0 (normalised units; beyond the paper) runs the policy on
    f − r·u(x) instead of f, with u(x) from the per-point uncertainty in ``uncertainty_dir``
    (``point_uncertainty.npz``; default ``udf_dir``); r = 0 is the paper's policy, unchanged.
    guidance: the policy's base DS, "geodesic" (default; ``GuidanceConfig``
    ``guidance_config``, its grid over the cloud's box grown to hold the starts) or "none"
    (the paper's attractor). A goal no start can reach is a ``GoalUnreachableError``.
    Every trajectory's closest approach to ``cloud`` ((N, 3) points, a ``PointCloud`` or a cloud
    file; default: the UDF's training points) is reported as ``closest_cloud_approach``.
    starts_in: "seen" (default): when ``cloud`` is an organised one-view scan in its sensor's
    frame (``vger_jax.cloud.seen_space``), random starts are drawn only in the free space it saw
    (not behind its surfaces, where no robot can be known to be); otherwise, and with "box",
    anywhere in the box. The metrics record which (``starts_in``).
    A folder another process is writing is refused at once (``RunFolderBusy``).
    progress: a bar moving from inside the compiled rollout (quiet when stderr is not a terminal).
    Returns the metrics dictionary.
    """
    udf_dir = Path(udf_dir)
    if (start is None) == (random_starts is None):
        raise ValueError("give exactly one of start or random_starts")
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {goal.tolist()}")
    if starts_in not in STARTS_IN_CHOICES:
        raise ValueError(f"starts_in must be one of {STARTS_IN_CHOICES}, got {starts_in!r}")
    with run_folder_lock(out):
        t0 = time.perf_counter()
        field, points = load_rollout_field(
            udf_dir, uncertainty_radius=uncertainty_radius, uncertainty_dir=uncertainty_dir
        )
        if isinstance(cloud, (str, Path)):
            cloud = load_cloud(Path(cloud))
        seen = None
        if isinstance(cloud, PointCloud):
            if starts_in == "seen" and random_starts is not None:
                seen = seen_space(cloud)
            cloud = cloud.points
        starts, start_source = choose_starts(
            field,
            points,
            goal,
            start=start,
            random_starts=random_starts,
            seed=seed,
            goal_tolerance=goal_tolerance,
            min_start_clearance=min_start_clearance,
            seen=seen,
        )
        load_s = time.perf_counter() - t0
        outcome = compute_rollouts(
            field,
            goal,
            starts,
            config=config,
            steps=steps,
            dt=dt,
            integrator=integrator,
            goal_tolerance=goal_tolerance,
            robot_radius=robot_radius,
            guidance=guidance,
            guidance_config=guidance_config,
            box=guidance_box(points, goal, starts),
            cloud=points if cloud is None else cloud,
            progress_fn=progress_bar("vger rollout", enabled=progress),
        )
        metrics = rollout_metrics(
            outcome, udf_dir=udf_dir, start_source=start_source, uncertainty_radius=uncertainty_radius, load_s=load_s
        )
        metrics["starts_in"] = "given" if random_starts is None else ("seen" if seen is not None else "box")
        figures = render_rollout_figures(outcome, points=points, title=f"Rollouts on {udf_dir.name}")
        write_rollout_folder(out, outcome, figures, metrics)
    return metrics


def summarize_rollout(metrics: dict, out) -> str:
    """A few lines for the terminal."""
    s = metrics["summary"]
    lines = [
        f"rollouts: {out}  ({metrics['num_starts']} starts: {metrics['start_source']}; "
        f"{metrics['steps']} steps of {metrics['dt']:g}, {metrics['integrator']})",
        f"  policy: {policy_line(metrics.get('policy'))}",
        f"  reached {100 * s['reached_fraction']:.1f}%  collided {100 * s['collision_fraction']:.1f}%  "
        f"min distance {s['min_distance']:.4g}  mean path ratio {s['mean_path_ratio']:.3f}",
    ]
    if s.get("closest_cloud_approach") is not None:
        lines.append(f"  closest approach to the cloud {s['closest_cloud_approach']:.4g}")
    lines += [f"  warning: {w}" for w in metrics["warnings"]]
    return "\n".join(lines)


def policy_line(record: Mapping | None) -> str:
    """One line naming the policy of a metrics record's ``policy`` entry."""
    if not record:
        return "paper metric policy (attractor base)"
    line = f"{record['name']}, {record['frame']} frame"
    if record.get("guidance") == "geodesic":
        line += (
            f", r = {record['r_world']:.4g} (world units), grid {'x'.join(map(str, record['grid_resolution']))}"
            f" built in {record['grid_build_s']:.2f} s + map {record['map_build_s']:.2f} s"
        )
    return line


__all__ = [
    "METRICS_FILE",
    "ROLLOUT_FIGURE",
    "TRAJECTORIES_FILE",
    "VECTOR_FIELD_FIGURE",
    "choose_starts",
    "guidance_box",
    "load_rollout_field",
    "policy_line",
    "render_rollout_figures",
    "rollout_command",
    "rollout_metrics",
    "sample_starts",
    "start_box",
    "summarize_rollout",
    "write_rollout_folder",
]
