"""``vger arm``: a trained UDF folder and a goal in, joint trajectories + metrics + a figure out.

Everything is computed and rendered in memory first; only then are the files written, each
atomically (``vger_jax.storage``), metrics last. An error before that leaves ``out`` as it was.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np

from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json

TRAJECTORIES_FILE = "arm_trajectories.npz"
METRICS_FILE = "arm_metrics.json"
FIGURE_FILE = "arm.png"


def _starts(arm, q0, batch: int, spread: float, seed: int) -> np.ndarray:
    """(batch, n) start configurations: q0 first, then q0 + U(-spread, spread) per joint,
    clipped into the limits (2% of each range inside them)."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    lower, upper = np.asarray(arm.q_lower, np.float64), np.asarray(arm.q_upper, np.float64)
    margin = 0.02 * (upper - lower)
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-spread, spread, (batch - 1, len(q0)))
    others = np.clip(q0 + jitter, lower + margin, upper - margin)
    return np.concatenate([q0[None], others], 0)


def _per_trajectory(result, arm, clearance, reference, goal) -> dict:
    from vger_jax.arm.metrics import limit_violations, path_deviation, tracking_summary

    ee = np.asarray(result.ee_path)
    rows = []
    for b in range(ee.shape[0]):
        deviation = path_deviation(ee[b], reference[b], ee[b, 0], goal)
        limits = limit_violations(np.asarray(result.joints[b]), arm.q_lower, arm.q_upper,
                                  np.asarray(result.joint_velocities[b]), arm.velocity_limit)
        rows.append({
            "reached_step": int(result.reached_step[b]),
            "final_ee_error": float(result.final_ee_error[b]),
            "final_ee_position": ee[b, -1].tolist(),
            "min_sphere_clearance": clearance[b].min(0).tolist(),
            "min_clearance": float(clearance[b].min()),
            "min_ee_field_distance": float(result.min_ee_distance[b]),
            "path_vs_task_space": deviation,
            **limits,
        })
    tracking = tracking_summary(None if result.tracking_error is None else np.asarray(result.tracking_error),
                                None if result.velocity_tracking_error is None else np.asarray(result.velocity_tracking_error))
    summary = {
        "reached_fraction": float(np.mean([r["reached_step"] >= 0 for r in rows])),
        "collision_fraction": float(np.mean([r["min_clearance"] < 0 for r in rows])),
        "min_clearance": float(min(r["min_clearance"] for r in rows)),
        "mean_final_ee_error": float(np.mean([r["final_ee_error"] for r in rows])),
        "mean_normalized_frechet_vs_task_space": float(np.mean([r["path_vs_task_space"]["normalized_frechet"] for r in rows])),
        "position_limit_violations": int(sum(r["position_violations"] for r in rows)),
        "velocity_limit_violations": int(sum(r["velocity_violations"] for r in rows)),
        "tracking": tracking,
    }
    return {"summary": summary, "per_trajectory": rows}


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
) -> dict:
    """Drives arm ``model`` with the metric policy of the UDF in ``udf_dir`` towards ``goal``.

    goal: (3,) m in the UDF's frame (the arm's world frame; the UDF must be in metres);
    q0: (n,) rad start configuration, default the model's ``home`` keyframe; batch: number
    of starts (q0, then q0 jittered by U(+-q0_spread) rad per joint, seed ``seed``);
    base_position (3,) m and base_yaw rad place the arm's base in the scene; steps x dt s of
    control; avoidance: "whole_arm" or "ee" (the paper); compare: also run the other mode
    and report both (link clearance is the point of the comparison); dynamics: step MJX
    dynamics with the model's servos instead of kinematic integration; model: a shipped name
    or the path of an MJCF file that follows docs/ROBOTS.md.

    Clearance is measured against the UDF's training points (the geometry the UDF was fitted
    to, by a KD-tree), or against the UDF itself when the folder has none.
    Writes into ``out``: arm_trajectories.npz (joints (B, T+1, n), joint_velocities
    (B, T, n), ee_path (B, T+1, 3), sphere_paths (B, T+1, S, 3), clearance (B, T+1, S),
    task_path (B, T+1, 3), the same prefixed ``compare_`` for the other mode, goal, starts,
    dt), arm_metrics.json and arm.png. Returns the metrics dictionary. Raises ArmModelError
    for an unknown model (listing the valid ones), JointLimitError for q0 outside the limits.
    """
    import jax
    import jax.numpy as jnp

    from vger_jax.arm.control import AVOIDANCE, ArmConfig, make_controller
    from vger_jax.arm.kinematics import forward_kinematics, link_positions
    from vger_jax.arm.metrics import sphere_clearance_series, task_space_reference
    from vger_jax.arm.model import check_configuration, closest_reachable, load_arm, yaw_quat
    from vger_jax.arm.rollout import arm_rollout
    from vger_jax.policy.metric import PolicyConfig, make_policy
    from vger_jax.viz.arm_figures import arm_path_figure
    from vger_jax.viz.policy_figures import figure_png

    udf_dir, out = Path(udf_dir), Path(out)
    goal = np.asarray(goal, np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {np.asarray(goal).tolist()}")
    if avoidance not in AVOIDANCE:
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {avoidance!r}")
    arm = load_arm(model, base_position=base_position, base_quat=yaw_quat(float(base_yaw)))
    q0 = check_configuration(arm, arm.home if q0 is None else q0)
    if q0.ndim != 1:
        raise ValueError(f"q0 must be one configuration ({arm.n_joints},); use batch for several starts")
    starts = _starts(arm, q0, int(batch), float(q0_spread), seed)
    policy_config = policy_config or PolicyConfig(gain=2.0, max_speed=0.5)
    arm_config = arm_config or ArmConfig(avoidance=avoidance)

    from vger_jax.udf.model import load_udf_and_points

    t0 = time.perf_counter()
    field, points = load_udf_and_points(udf_dir)
    policy = make_policy(field, jnp.asarray(goal, jnp.float32), config=policy_config)
    warnings: list[str] = []
    reachable_point, reachable_distance = closest_reachable(arm, goal)
    if reachable_distance > goal_tolerance:
        warnings.append(
            f"goal {goal.tolist()} is out of reach of {model} at base {list(base_position)}: the closest reachable "
            f"point found is {np.round(reachable_point, 4).tolist()} ({reachable_distance:.4g} m away); "
            "the arm stops near it")
    start_spheres = np.asarray(_jitted(forward_kinematics)(arm, jnp.asarray(starts, jnp.float32)).sphere_positions)
    start_clearance = (sphere_clearance_series(start_spheres, arm.sphere_radius, points=points) if points is not None
                       else sphere_clearance_series(start_spheres, arm.sphere_radius, field=field))
    colliding = np.flatnonzero(start_clearance.min(-1) < 0)
    if len(colliding):
        warnings.append(f"{len(colliding)} of {len(starts)} start(s) already have a link sphere inside the geometry "
                        f"(clearance down to {start_clearance.min():.4g} m); the metric cannot pull them out")
    load_s = time.perf_counter() - t0

    def run(mode: str) -> dict:
        config = arm_config if mode == arm_config.avoidance else _replace(arm_config, avoidance=mode)
        controller = make_controller(policy, config)
        t = time.perf_counter()
        result = jax.block_until_ready(arm_rollout(arm, controller, jnp.asarray(starts, jnp.float32), steps=steps, dt=dt,
                                                   dynamics=dynamics, goal_tolerance=goal_tolerance))
        seconds = time.perf_counter() - t
        if not np.all(np.isfinite(np.asarray(result.joints))):
            raise FloatingPointError("the arm rollout produced non-finite joints; the UDF may be corrupt")
        spheres = np.asarray(result.sphere_paths)
        clearance = (sphere_clearance_series(spheres, arm.sphere_radius, points=points) if points is not None
                     else sphere_clearance_series(spheres, arm.sphere_radius, field=field))
        reference = task_space_reference(controller, np.asarray(result.ee_path)[:, 0], steps=steps, dt=dt)
        return {"result": result, "clearance": clearance, "reference": reference, "seconds": seconds,
                "metrics": _per_trajectory(result, arm, clearance, reference, goal)}

    modes = [avoidance] + ([m for m in AVOIDANCE if m != avoidance] if compare else [])
    runs = {mode: run(mode) for mode in modes}
    main = runs[avoidance]

    metrics = {
        "udf_dir": str(udf_dir),
        "model": arm.spec.model_id,  # a shipped name, or the absolute path of the user's MJCF file
        "base_position": list(map(float, base_position)),
        "base_yaw": float(base_yaw),
        "goal": goal.tolist(),
        "closest_reachable_point": reachable_point.tolist(),
        "closest_reachable_distance": reachable_distance,
        "num_starts": int(len(starts)),
        "steps": int(steps),
        "dt": float(dt),
        "integration": "mjx dynamics (position + velocity servos)" if dynamics else "kinematic",
        "avoidance": avoidance,
        "clearance_reference": "training points (KD-tree)" if points is not None else "the UDF itself",
        "policy_config": {k: getattr(policy_config, k) for k in policy_config.__dataclass_fields__},
        "arm_config": {k: getattr(arm_config, k) for k in arm_config.__dataclass_fields__},
        "warnings": warnings,
        "modes": {mode: r["metrics"] for mode, r in runs.items()},
        "timings_s": {"load_and_check": load_s, **{f"rollout_{m}_incl_compile": r["seconds"] for m, r in runs.items()}},
        "device": str(jax.devices()[0]),
        "host": platform.node(),
    }
    metrics["summary"] = main["metrics"]["summary"]

    result = main["result"]
    links = link_positions(arm, np.asarray(result.joints[0]))
    comparison = None
    if compare:
        other_mode = modes[1]
        other = runs[other_mode]
        comparison = {"label": other_mode.replace("_", "-") + " control", "clearance": other["clearance"][0],
                      "ee_path": np.asarray(other["result"].ee_path[0])}
    figure = arm_path_figure(
        links, np.asarray(result.sphere_paths[0]), np.asarray(arm.sphere_radius), np.asarray(result.ee_path[0]),
        goal=goal, joints=np.asarray(result.joints[0]), q_lower=np.asarray(arm.q_lower), q_upper=np.asarray(arm.q_upper),
        dt=dt, clearance=main["clearance"][0], task_path=main["reference"][0], obstacle_points=points,
        comparison=comparison, joint_names=arm.spec.joint_names,
        title=f"{model} on {udf_dir.name}: {avoidance.replace('_', '-')} control, start 0 of {len(starts)}")
    png = figure_png(figure)

    arrays = {"goal": goal, "starts": starts, "dt": np.asarray(dt)}
    for i, (mode, r) in enumerate(runs.items()):
        prefix = "" if i == 0 else "compare_"
        res = r["result"]
        arrays.update({
            f"{prefix}joints": np.asarray(res.joints),
            f"{prefix}joint_velocities": np.asarray(res.joint_velocities),
            f"{prefix}ee_path": np.asarray(res.ee_path),
            f"{prefix}sphere_paths": np.asarray(res.sphere_paths),
            f"{prefix}clearance": r["clearance"],
            f"{prefix}task_path": r["reference"],
        })
        if res.tracking_error is not None:
            arrays[f"{prefix}tracking_error"] = np.asarray(res.tracking_error)
        arrays[f"{prefix}mode"] = np.asarray(mode)
    out.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(out / TRAJECTORIES_FILE, **arrays)
    atomic_write_bytes(out / FIGURE_FILE, png)
    atomic_write_json(out / METRICS_FILE, metrics)  # last: its presence marks a complete run
    return metrics


_JITTED: dict = {}


def _jitted(function):
    """One ``jax.jit`` wrapper per function for the process, so repeated commands reuse it."""
    import jax

    if function not in _JITTED:
        _JITTED[function] = jax.jit(function)
    return _JITTED[function]


def _replace(config, **changes):
    import dataclasses

    return dataclasses.replace(config, **changes)


def summarize_arm(metrics: dict, out) -> str:
    """A few lines for the terminal."""
    lines = [f"arm: {out}  ({metrics['model']}, {metrics['num_starts']} start(s), {metrics['steps']} steps of "
             f"{metrics['dt']:g} s, {metrics['integration']})"]
    for mode, m in metrics["modes"].items():
        s = m["summary"]
        lines.append(f"  {mode:9s} reached {100 * s['reached_fraction']:.0f}%  colliding {100 * s['collision_fraction']:.0f}%  "
                     f"min clearance {s['min_clearance']:+.4f} m  final error {s['mean_final_ee_error']:.4f} m  "
                     f"limit violations {s['position_limit_violations'] + s['velocity_limit_violations']}")
    lines += [f"  warning: {w}" for w in metrics["warnings"]]
    return "\n".join(lines)


__all__ = ["FIGURE_FILE", "METRICS_FILE", "TRAJECTORIES_FILE", "arm_command", "summarize_arm"]
