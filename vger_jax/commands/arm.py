"""``vger arm``: a trained UDF folder and a goal in, joint trajectories + metrics + a figure out.

read (``load_udf_and_points``) -> compute ``arm_starts`` and ``compute_arm_rollouts``
(``vger_jax.arm.drive``, an ``ArmOutcome``) -> render ``render_arm_figure`` -> write
``write_arm_folder``; ``arm_command`` chains them under the run-folder lock. Everything is
computed and rendered in memory first; only then are the files written, each atomically
(``vger_jax.storage``), metrics last. An error before that leaves ``out`` as it was.
"""

from __future__ import annotations

import platform
from collections.abc import Mapping
from pathlib import Path

import jax
import numpy as np

from vger_jax import layout
from vger_jax.progress import progress_bar
from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json, run_folder_lock
from vger_jax.udf.model import load_udf_and_points
from vger_jax.viz.figures import figure_png

TRAJECTORIES_FILE = layout.ARM_TRAJECTORIES_FILE
METRICS_FILE = layout.ARM_METRICS_FILE
FIGURE_FILE = layout.ARM_FIGURE_FILE


def arm_metrics(outcome, *, udf_dir, model: str, base_position, base_yaw: float) -> dict:
    """The ``arm_metrics.json`` record of an ``ArmOutcome``: settings, warnings, per mode
    summary and per trajectory, timings, where it ran; ``summary`` is the asked-for mode's."""
    metrics = {
        "udf_dir": str(udf_dir),
        "model": model,
        "base_position": list(map(float, base_position)),
        "base_yaw": float(base_yaw),
        "goal": outcome.goal.tolist(),
        "closest_reachable_point": outcome.reachable_point.tolist(),
        "closest_reachable_distance": outcome.reachable_distance,
        "num_starts": int(len(outcome.starts)),
        "steps": outcome.steps,
        "dt": outcome.dt,
        "integration": "mjx dynamics (position + velocity servos)" if outcome.dynamics else "kinematic",
        "kinematics": outcome.arm.kinematics,  # how the controller's kinematics were computed: chain or mjx
        "avoidance": outcome.avoidance,
        "clearance_reference": outcome.clearance_reference,
        "policy_config": {k: getattr(outcome.policy_config, k) for k in outcome.policy_config.__dataclass_fields__},
        "policy": outcome.policy_record(),
        "arm_config": {k: getattr(outcome.arm_config, k) for k in outcome.arm_config.__dataclass_fields__},
        "warnings": list(outcome.warnings),
        "modes": {mode: run.metrics for mode, run in outcome.runs.items()},
        "timings_s": {
            "load_and_check": outcome.check_seconds,
            "guidance_grid": outcome.guidance_info.get("grid_build_s"),
            "guidance_map": outcome.guidance_info.get("map_build_s"),
            **{f"rollout_{m}_incl_compile": run.seconds for m, run in outcome.runs.items()},
        },
        "device": str(jax.devices()[0]),
        "host": platform.node(),
    }
    metrics["summary"] = outcome.main.metrics["summary"]
    return metrics


def render_arm_figure(outcome, *, title: str):
    """Start 0 of the asked-for mode: the arm along its path in the scene, link clearance over
    time, joints against their limits; the other mode's path and clearance beside it."""
    # The arm stage imports MuJoCo (about 1.5 s): imported when an arm command runs, so that
    # importing the commands (and `vger --help`) stays light.
    from vger_jax.arm.kinematics import link_positions
    from vger_jax.viz.arm_figures import arm_path_figure

    arm, main = outcome.arm, outcome.main
    result = main.result
    comparison = None
    others = [run for mode, run in outcome.runs.items() if mode != outcome.avoidance]
    if others:
        other = others[0]
        comparison = {
            "label": other.mode.replace("_", "-") + " control",
            "clearance": other.clearance[0],
            "ee_path": np.asarray(other.result.ee_path[0]),
        }
    return arm_path_figure(
        link_positions(arm, np.asarray(result.joints[0])),
        np.asarray(result.sphere_paths[0]),
        np.asarray(arm.sphere_radius),
        np.asarray(result.ee_path[0]),
        goal=outcome.goal,
        joints=np.asarray(result.joints[0]),
        q_lower=np.asarray(arm.q_lower),
        q_upper=np.asarray(arm.q_upper),
        dt=outcome.dt,
        clearance=main.clearance[0],
        task_path=main.reference[0],
        obstacle_points=outcome.points,
        comparison=comparison,
        joint_names=arm.spec.joint_names,
        title=title,
    )


def write_arm_folder(out, outcome, figure, metrics: Mapping) -> Path:
    """Writes ``arm_trajectories.npz``, ``arm.png`` and ``arm_metrics.json`` (last: it marks a
    complete run) into ``out``."""
    folder = layout.ArmFolder(out)
    png = figure_png(figure)
    folder.root.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(folder.trajectories, **outcome.arrays())
    atomic_write_bytes(folder.figure, png)
    atomic_write_json(folder.metrics, metrics)
    return folder.root


def arm_command(
    udf_dir,
    goal,
    *,
    out,
    q0=None,
    batch: int = 1,
    model: str = "panda",
    base_position=(0.0, 0.0, 0.0),
    base_yaw: float = 0.0,
    steps: int = 600,
    dt: float = 0.01,
    avoidance: str = "whole_arm",
    compare: bool = True,
    dynamics: bool = False,
    goal_tolerance: float = 0.01,
    q0_spread: float = 0.3,
    seed: int = 0,
    policy_config=None,
    arm_config=None,
    guidance: str = "geodesic",
    guidance_config=None,
    progress: bool = True,
    kinematics: str | None = None,
) -> dict:
    """Drives arm ``model`` with the metric policy of the UDF in ``udf_dir`` towards ``goal``.

    goal: (3,) m in the UDF's frame (the arm's world frame; the UDF must be in metres);
    q0: (n,) rad start configuration, default the model's ``home`` keyframe; batch: number
    of starts (q0, then q0 jittered by U(+-q0_spread) rad per joint, seed ``seed``);
    base_position (3,) m and base_yaw rad place the arm's base in the scene; steps x dt s of
    control; avoidance: "whole_arm" or "ee" (the paper); compare: also run the other mode
    and report both (link clearance is the point of the comparison); dynamics: step MJX
    dynamics with the model's servos instead of kinematic integration; model: a shipped name
    or the path of an MJCF file that follows docs/ROBOTS.md; guidance: the end effector's
    task-space policy, "geodesic" (default; ``GuidanceConfig`` ``guidance_config``) or
    "none" (the paper's attractor), with the link spheres' avoidance in either. kinematics:
    the arm's forward kinematics, "chain" or "mjx" (``load_arm``'s; None, the default: "chain"
    where the model allows it, else "mjx"), recorded in the metrics.

    Clearance is measured against the UDF's training points (the geometry the UDF was fitted
    to, by a KD-tree), or against the UDF itself when the folder has none.
    Writes into ``out``: arm_trajectories.npz (joints (B, T+1, n), joint_velocities
    (B, T, n), ee_path (B, T+1, 3), sphere_paths (B, T+1, S, 3), clearance (B, T+1, S),
    task_path (B, T+1, 3), the same prefixed ``compare_`` for the other mode, goal, starts,
    dt), arm_metrics.json and arm.png. Returns the metrics dictionary. Raises ArmModelError
    for an unknown model or kinematics (listing the valid ones), JointLimitError for q0 outside the limits,
    RunFolderBusy (at once) for a folder another process is writing. progress: a bar moving
    from inside the compiled rollouts (quiet when stderr is not a terminal).
    """
    from vger_jax.arm.control import AVOIDANCE  # MuJoCo: see render_arm_figure
    from vger_jax.arm.drive import arm_starts, compute_arm_rollouts
    from vger_jax.arm.model import check_configuration, load_arm, yaw_quat

    udf_dir = Path(udf_dir)
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {np.asarray(goal).tolist()}")
    if avoidance not in AVOIDANCE:
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {avoidance!r}")
    arm = load_arm(model, base_position=base_position, base_quat=yaw_quat(float(base_yaw)), kinematics=kinematics)
    q0 = check_configuration(arm, arm.home if q0 is None else q0)
    if q0.ndim != 1:
        raise ValueError(f"q0 must be one configuration ({arm.n_joints},); use batch for several starts")
    starts = arm_starts(arm, q0, int(batch), float(q0_spread), seed)
    with run_folder_lock(out):
        field, points = load_udf_and_points(udf_dir)
        outcome = compute_arm_rollouts(
            arm,
            field,
            goal,
            starts,
            points=points,
            avoidance=avoidance,
            compare=compare,
            steps=steps,
            dt=dt,
            dynamics=dynamics,
            goal_tolerance=goal_tolerance,
            policy_config=policy_config,
            arm_config=arm_config,
            name=model,
            guidance=guidance,
            guidance_config=guidance_config,
            progress_fn=progress_bar("vger arm", enabled=progress),
        )
        # a shipped name, or the absolute path of the user's MJCF file (the viewer reloads it)
        metrics = arm_metrics(
            outcome, udf_dir=udf_dir, model=arm.spec.model_id, base_position=base_position, base_yaw=base_yaw
        )
        title = (
            f"{Path(str(model)).stem} on {udf_dir.name}: {avoidance.replace('_', '-')} control, start 0 of "
            f"{len(outcome.starts)}"
        )
        write_arm_folder(out, outcome, render_arm_figure(outcome, title=title), metrics)
    return metrics


def summarize_arm(metrics: dict, out) -> str:
    """A few lines for the terminal."""
    lines = [
        f"arm: {out}  ({metrics['model']}, {metrics['num_starts']} start(s), {metrics['steps']} steps of "
        f"{metrics['dt']:g} s, {metrics['integration']})"
    ]
    if metrics.get("policy"):
        from vger_jax.commands.rollout import policy_line

        lines.append(f"  task-space policy: {policy_line(metrics['policy'])}")
    for mode, m in metrics["modes"].items():
        s = m["summary"]
        lines.append(
            f"  {mode:9s} reached {100 * s['reached_fraction']:.0f}%  colliding {100 * s['collision_fraction']:.0f}%  "
            f"min clearance {s['min_clearance']:+.4f} m  final error {s['mean_final_ee_error']:.4f} m  "
            f"limit violations {s['position_limit_violations'] + s['velocity_limit_violations']}"
        )
    lines += [f"  warning: {w}" for w in metrics["warnings"]]
    return "\n".join(lines)


__all__ = [
    "FIGURE_FILE",
    "METRICS_FILE",
    "TRAJECTORIES_FILE",
    "arm_command",
    "arm_metrics",
    "render_arm_figure",
    "summarize_arm",
    "write_arm_folder",
]
