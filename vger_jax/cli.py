"""The ``vger`` command line. Each subcommand is a typed function; tyro turns its signature
and docstring into flags and help, so the two cannot drift apart."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

Preset = Literal["quick", "paper"]


def demo(out: Path = Path("runs/demo"), preset: Optional[Preset] = None, seed: int = 0) -> None:
    """Runs the main job on the embedded default: fits a UDF to the shipped synthetic tabletop
    cloud and writes the UDF, metrics.json and fit.png into OUT.

    Args:
        out: Run folder (created; a re-run with the same settings resumes or re-reports).
        preset: UDF recipe; default: quick on a CPU, paper on a GPU.
        seed: Seed for initialisation, sampling and noise.
    """
    import jax

    from vger_jax.cloud import default_cloud_path
    from vger_jax.udf.command import fit_command, summarize_fit

    preset = preset or ("quick" if jax.default_backend() == "cpu" else "paper")
    print(f"vger demo: fitting a UDF ({preset} preset) to the embedded synthetic default cloud")
    metrics = fit_command(default_cloud_path(), out / "udf", preset=preset, seed=seed)
    print(summarize_fit(metrics, out / "udf"))


def fit(
    cloud: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="CLOUD")],
    out: Path,
    preset: Preset = "quick",
    steps: Optional[int] = None,
    seed: int = 0,
    n_points: Optional[int] = None,
    confidence_percentile: Optional[float] = None,
    confidence_threshold: Optional[float] = None,
    nn_backend: Literal["auto", "kdtree", "brute"] = "auto",
    far_fraction: Optional[float] = None,
) -> None:
    """Fits a SIREN unsigned distance field to a point cloud (PLY, PCD, XYZ or NPZ).

    Writes into OUT: udf.json + udf_params.msgpack (the field), training_points.npz,
    checkpoint/ (an interrupted fit resumes when re-run), metrics.json (loss curve, accuracy,
    timings) and fit.png (field slices with the points, loss curve).

    Args:
        cloud: Point cloud file.
        out: Output folder (new, empty, or an earlier run of the same fit).
        preset: quick (CPU, about a minute) or paper (the paper's 16 000-step recipe).
        steps: Total optimiser steps (default: the preset's).
        seed: Seed for initialisation, sampling and noise.
        n_points: Points kept after filtering, |P| (default: the preset's).
        confidence_percentile: Drop points below this percentile of confidence.
        confidence_threshold: Drop points with confidence below this value.
        nn_backend: Exact nearest-neighbour targets: kdtree (host), brute (in jit), auto.
        far_fraction: Share of queries drawn uniformly in the box, teaching the field far from
            the points (not in the paper; quick preset: 0.25, paper preset: 0).
    """
    from vger_jax.udf.command import fit_command, summarize_fit

    overrides = {k: v for k, v in dict(n_points=n_points, confidence_percentile=confidence_percentile,
                                       confidence_threshold=confidence_threshold,
                                       far_fraction=far_fraction).items() if v is not None}
    metrics = fit_command(cloud, out, preset=preset, steps=steps, seed=seed, nn_backend=nn_backend, **overrides)
    print(summarize_fit(metrics, out))


def rollout(
    udf_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="UDF_DIR")],
    goal: tuple[float, float, float],
    out: Path,
    start: Optional[tuple[float, float, float]] = None,
    random_starts: Optional[int] = None,
    steps: int = 1000,
    dt: float = 0.01,
    integrator: Literal["euler", "rk4"] = "rk4",
    goal_tolerance: float = 0.02,
    seed: int = 0,
) -> None:
    """Rolls the metric-modulated policy out on a trained UDF towards GOAL.

    Writes into OUT: trajectories.npz, rollout_metrics.json (success, path length, clearance,
    smoothness per trajectory), rollout.png (trajectories over the cloud and a field slice)
    and vector_field.png (base vs modulated flow on that slice, like the paper's Fig. 5).

    Args:
        udf_dir: Folder written by `vger fit`.
        goal: Goal position X Y Z, in the cloud's units.
        out: Output folder.
        start: One start X Y Z (or use --random-starts).
        random_starts: Number of random starts in the scene's box, clear of obstacles.
        steps: Integration steps T.
        dt: Step size.
        integrator: euler or rk4.
        goal_tolerance: Distance at which a trajectory counts as arrived and holds still.
        seed: Seed for the random starts.
    """
    from vger_jax.policy.command import rollout_command, summarize_rollout

    metrics = rollout_command(udf_dir, goal, out=out, start=start, random_starts=random_starts, steps=steps,
                              dt=dt, integrator=integrator, goal_tolerance=goal_tolerance, seed=seed)
    print(summarize_rollout(metrics, out))


def arm(
    udf_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="UDF_DIR")],
    goal: tuple[float, float, float],
    out: Path = Path("runs/arm"),
    q0: Optional[tuple[float, ...]] = None,
    batch: int = 1,
    model: str = "panda",
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    base_yaw: float = 0.0,
    steps: int = 600,
    dt: float = 0.01,
    avoidance: Literal["whole_arm", "ee"] = "whole_arm",
    compare: bool = True,
    dynamics: bool = False,
    seed: int = 0,
) -> None:
    """Drives a robot arm (MJX kinematics, damped pseudoinverse) with the UDF's policy.

    Writes into OUT: arm_trajectories.npz (joint and sphere trajectories), arm_metrics.json
    (end-effector path vs the task-space trajectory, link clearance, joint-limit violations)
    and arm.png (the arm along its path in the scene).

    Args:
        udf_dir: Folder written by `vger fit`.
        goal: End-effector goal X Y Z, in the cloud's units.
        out: Output folder.
        q0: Start configuration (default: the model's home pose).
        batch: Number of rollouts (random perturbations of q0 beyond the first).
        model: Arm model: panda (7-DoF) or planar3.
        base_position: Arm base position in the scene.
        base_yaw: Arm base rotation about z, radians.
        steps: Control steps.
        dt: Control period, seconds.
        avoidance: whole_arm (metric on every link sphere) or ee (end effector only, as the paper).
        compare: Also run the other avoidance mode and report both.
        dynamics: Step MJX dynamics with servos tracking the commanded joint velocity.
        seed: Seed for the perturbed starts.
    """
    from vger_jax.arm.command import arm_command, summarize_arm

    metrics = arm_command(udf_dir, goal, out=out, q0=q0, batch=batch, model=model, base_position=base_position,
                          base_yaw=base_yaw, steps=steps, dt=dt, avoidance=avoidance, compare=compare,
                          dynamics=dynamics, seed=seed)
    print(summarize_arm(metrics, out))


COMMANDS = {"demo": demo, "fit": fit, "rollout": rollout, "arm": arm}


def _user_errors() -> tuple[type[BaseException], ...]:
    from vger_jax.arm import ArmModelError, JointLimitError
    from vger_jax.cloud import CloudError
    from vger_jax.udf import RunMismatchError, UDFFormatError

    return (ArmModelError, JointLimitError, CloudError, RunMismatchError, UDFFormatError, FileNotFoundError, FileExistsError, ValueError,
            FloatingPointError)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vger`` console script. Returns the exit status."""
    import vger_jax  # noqa: F401  (sets the XLA flags before jax starts)

    try:
        tyro.extras.subcommand_cli_from_dict(COMMANDS, prog="vger", args=argv,
                                             description="VGER in JAX: one image to a collision-avoiding policy.")
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:
        print("vger: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130
    except _user_errors() as err:
        print(f"vger: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
