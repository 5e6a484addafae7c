"""The ``vger`` command line. Each subcommand is a typed function; tyro turns its signature
and docstring into flags and help, so the two cannot drift apart."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from vger_jax.pipeline.command import DemoCommand, RunCommand

Preset = Literal["quick", "quick_siren", "paper", "paper_grid"]
Guidance = Literal["geodesic", "none"]


def fit(
    cloud: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="CLOUD")],
    out: Path,
    preset: Preset = "quick",
    steps: int | None = None,
    seed: int = 0,
    n_points: int | None = None,
    confidence_percentile: float | None = None,
    confidence_threshold: float | None = None,
    nn_backend: Literal["auto", "kdtree", "brute"] = "auto",
    far_fraction: float | None = None,
    sensor_filter: Literal["preset", "always", "off"] = "preset",
    tensorboard: Path | None = None,
) -> None:
    """Fits a SIREN unsigned distance field to a point cloud (PLY, PCD, XYZ or NPZ).

    Writes into OUT: udf.json + udf_params.msgpack (the field), training_points.npz,
    checkpoint/ (an interrupted fit resumes when re-run), metrics.json (loss curve, accuracy,
    timings), history.csv (one row per step) and fit.png (field slices with the points, loss curve).

    Args:
        cloud: Point cloud file.
        out: Output folder (new, empty, or an earlier run of the same fit).
        preset: quick (the CPU default, 1200 steps: distance grid blended with the SIREN,
            phantom-free; organised scans cleaned: on the pixel grid of an organised PCD or NPZ,
            flying pixels dropped and depth noise smoothed, or a sparse-point filter when only
            NaN rows are left of the grid),
            quick_siren (the SIREN alone, the former quick), paper (the paper's 16 000-step
            recipe, phantom-prone) or paper_grid (the paper's recipe with the distance grid).
        steps: Total optimiser steps (default: the preset's).
        seed: Seed for initialisation, sampling and noise.
        n_points: Points kept after filtering, |P| (default: the preset's).
        confidence_percentile: Drop points below this percentile of confidence.
        confidence_threshold: Drop points with confidence below this value.
        nn_backend: Exact nearest-neighbour targets: kdtree (host), brute (in jit), auto.
        far_fraction: Share of queries drawn uniformly in the box, teaching the SIREN far from
            the points (not in the paper; quick_siren preset: 0.25; quick, paper and paper_grid: 0;
            with the distance grid, quick and paper_grid, the grid answers far from the points).
        sensor_filter: The scan cleaning against flying pixels: preset (quick: on an organised
            scan's pixel grid, the flying-pixel filter (keeping grazing surfaces) and smoothing,
            and free-space carving on a grid of several views; on a cloud with NaN rows
            but no grid, the sparse-point filter; the other presets: off), always (quick's, plus the
            sparse-point filter on every cloud, also one without NaN rows, e.g. a scan saved with its
            no-return pixels removed) or off (none of them).
        tensorboard: Also write the loss terms as TensorBoard scalars into this folder (needs tensorboardX).
    """
    from vger_jax.commands.fit import fit_command, summarize_fit
    from vger_jax.udf import UDFConfig

    overrides: dict[str, Any] = {
        k: v
        for k, v in dict(
            n_points=n_points,
            confidence_percentile=confidence_percentile,
            confidence_threshold=confidence_threshold,
            far_fraction=far_fraction,
        ).items()
        if v is not None
    }
    if sensor_filter == "off":
        overrides.update(outlier_factor=None, flying_factor=None, smooth_factor=None, carve_margin=None)
    elif sensor_filter == "always":
        chosen, quick = UDFConfig.preset(preset), UDFConfig.quick()
        for name in ("outlier_factor", "flying_factor", "smooth_factor", "carve_margin"):
            overrides[name] = getattr(chosen, name) or getattr(quick, name)
        if chosen.flying_factor is None:  # quick's whole flying-pixel filter, not its factor alone
            for name in ("flying_min_support", "flying_ramps", "flying_stretched"):
                overrides[name] = getattr(quick, name)
        if chosen.smooth_factor is None:
            overrides["smooth_fit"] = quick.smooth_fit
        overrides["outlier_when"] = "always"
    metrics = fit_command(
        cloud, out, preset=preset, steps=steps, seed=seed, nn_backend=nn_backend, tensorboard=tensorboard, **overrides
    )
    print(summarize_fit(metrics, out))


def rollout(
    udf_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="UDF_DIR")],
    goal: tuple[float, float, float],
    out: Path,
    start: tuple[float, float, float] | None = None,
    random_starts: int | None = None,
    steps: int = 1000,
    dt: float = 0.01,
    integrator: Literal["euler", "rk4"] = "rk4",
    goal_tolerance: float = 0.02,
    seed: int = 0,
    uncertainty_radius: float = 0.0,
    uncertainty_dir: Path | None = None,
    guidance: Guidance = "geodesic",
    guidance_resolution: int = 64,
    guidance_clearance: float | None = None,
    guidance_metric: Literal["approach", "both"] = "approach",
    cloud: Path | None = None,
    starts_in: Literal["seen", "box"] = "seen",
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
        uncertainty_radius: Beyond the paper: run the policy on f - r*u(x), r in normalised units
            (0 = the paper's policy); u(x) from point_uncertainty.npz (written by `vger run` in its cloud/).
        uncertainty_dir: Folder holding point_uncertainty.npz (default: UDF_DIR).
        guidance: Base DS of the policy: geodesic (around obstacles, beyond the paper; the
            default) or none (the paper's straight-line attractor).
        guidance_resolution: Geodesic guidance: grid samples along each axis.
        guidance_clearance: Geodesic guidance: clearance r in normalised units (default: the
            metric's half-weight distance + 0.02).
        guidance_metric: Geodesic guidance: the metric over it, approach (removes only the
            velocity towards a surface, so a start closer than r can leave; the default) or both
            (the paper's two-sided metric). --guidance none always uses the paper's.
        cloud: Full-resolution cloud file to measure each trajectory's closest approach
            against (default: the UDF's training points).
        starts_in: Where --random-starts are drawn: seen (when --cloud is an organised
            one-view scan in its sensor's frame, only in the free space it saw, not behind its
            surfaces; else the box) or box (anywhere in the box).
    """
    from vger_jax.commands.rollout import rollout_command, summarize_rollout
    from vger_jax.policy.guidance import GuidanceConfig

    metrics = rollout_command(
        udf_dir,
        goal,
        out=out,
        start=start,
        random_starts=random_starts,
        steps=steps,
        dt=dt,
        integrator=integrator,
        goal_tolerance=goal_tolerance,
        seed=seed,
        uncertainty_radius=uncertainty_radius,
        uncertainty_dir=uncertainty_dir,
        guidance=guidance,
        cloud=cloud,
        starts_in=starts_in,
        guidance_config=GuidanceConfig(
            resolution=guidance_resolution, clearance=guidance_clearance, metric_sides=guidance_metric
        ),
    )
    print(summarize_rollout(metrics, out))


def arm(
    udf_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="UDF_DIR")],
    goal: tuple[float, float, float],
    out: Path = Path("runs/arm"),
    q0: tuple[float, ...] | None = None,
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
    guidance: Guidance = "geodesic",
    guidance_resolution: int = 64,
    guidance_metric: Literal["approach", "both"] = "approach",
    kinematics: Literal["chain", "mjx"] | None = None,
) -> None:
    """Drives a robot arm (MuJoCo model, damped pseudoinverse) with the UDF's policy.

    Writes into OUT: arm_trajectories.npz (joint and sphere trajectories), arm_metrics.json
    (end-effector path vs the task-space trajectory, link clearance, joint-limit violations)
    and arm.png (the arm along its path in the scene).

    Args:
        udf_dir: Folder written by `vger fit`.
        goal: End-effector goal X Y Z, in the cloud's units.
        out: Output folder.
        q0: Start configuration (default: the model's home pose).
        batch: Number of rollouts (random perturbations of q0 beyond the first).
        model: Arm model: panda (7-DoF), ur5e (6-DoF), planar3, or the path of your own MJCF file (docs/ROBOTS.md).
        base_position: Arm base position in the scene.
        base_yaw: Arm base rotation about z, radians.
        steps: Control steps.
        dt: Control period, seconds.
        avoidance: whole_arm (metric on every link sphere) or ee (end effector only, as the paper).
        compare: Also run the other avoidance mode and report both.
        dynamics: Step MJX dynamics with servos tracking the commanded joint velocity.
        seed: Seed for the perturbed starts.
        guidance: The end effector's task-space policy: geodesic (around obstacles, beyond the
            paper; the default) or none (the paper's attractor). The links avoid the field in either.
        guidance_resolution: Geodesic guidance: grid samples along each axis.
        guidance_metric: Geodesic guidance: the metric over it, approach (removes only the
            velocity towards a surface, so an end effector closer than r can leave; the default) or both
            (the paper's two-sided metric). --guidance none always uses the paper's.
        kinematics: How link and end-effector positions and Jacobians are computed: chain (the
            joint chain written out from the MuJoCo model, the default; agrees with C MuJoCo to
            float rounding and compiles 1.7-3.6x faster, BENCHMARKS.md) or mjx (MJX's kinematics). Default: chain,
            or mjx for a model the chain cannot reproduce (docs/ROBOTS.md).
    """
    from vger_jax._env import configure_xla_flags

    configure_xla_flags(arm=True)  # MJX's CPU flag, before the UDF is loaded (vger_jax._env)
    from vger_jax.commands.arm import arm_command, summarize_arm
    from vger_jax.policy.guidance import GuidanceConfig

    metrics = arm_command(
        udf_dir,
        goal,
        out=out,
        q0=q0,
        batch=batch,
        model=model,
        base_position=base_position,
        base_yaw=base_yaw,
        steps=steps,
        dt=dt,
        avoidance=avoidance,
        compare=compare,
        dynamics=dynamics,
        seed=seed,
        guidance=guidance,
        guidance_config=GuidanceConfig(resolution=guidance_resolution, metric_sides=guidance_metric),
        kinematics=kinematics,
    )
    print(summarize_arm(metrics, out))


def sweep(
    kind: Annotated[Literal["udf", "policy"], tyro.conf.Positional, tyro.conf.arg(metavar="KIND")],
    out: Path,
    grid: Annotated[tuple[tuple[str, ...], ...], tyro.conf.UseAppendAction, tyro.conf.arg(metavar="NAME=V1,V2")] = (),
    seeds: int = 1,
    seed: int = 0,
    steps: int | None = None,
    cloud: Path | None = None,
    preset: Preset = "quick",
    udf_dir: Path | None = None,
    scene: str | None = None,
    goal: tuple[float, float, float] | None = None,
    starts: int = 32,
    guidance: Guidance = "none",
    guidance_resolution: int = 64,
    guidance_metric: Literal["approach", "both"] = "approach",
    retry_failed: bool = False,
    shard: bool = False,
) -> None:
    """Hyperparameter sweep: every grid point x seed; the configurations that share shapes run
    in one vmapped compile (shape-changing settings in separate compiles). Writes into OUT:
    sweep.csv, sweep.json, sweep.png (heatmap for a 2-D grid), sweep_spec.json and groups/
    (finished groups, so an interrupted sweep resumes; a different grid is refused). A failed
    configuration (NaN, error) is recorded as failed, not fatal.

    udf: fits to CLOUD (default: the embedded synthetic default cloud) from the PRESET; grid
    names are UDFConfig fields (sigma_max, omega0, learning_rate, alpha_eik, width, ...).
    policy: rollouts on a `vger fit` folder (--udf-dir, --goal) or on a synthetic --scene's
    exact geometry (its tasks' goals); grid names are PolicyConfig fields (k, beta, eps, gain,
    max_speed) and rollout settings (steps, dt, integrator, goal_tolerance, robot_radius).

    Args:
        kind: udf or policy.
        out: Sweep folder.
        grid: NAME=V1,V2,... entries (repeat --grid, or several after one --grid).
        seeds: Seeds per grid point (seed, seed+1, ...).
        seed: First seed.
        steps: Training steps (udf) or rollout steps (policy) for every configuration.
        cloud: Point cloud of a udf sweep.
        preset: Base UDF recipe of a udf sweep.
        udf_dir: `vger fit` folder of a policy sweep.
        scene: Synthetic scene of a policy sweep (exact geometry).
        goal: Goal X Y Z of a policy sweep on --udf-dir (cloud units).
        starts: Random starts per seed (policy).
        guidance: Base DS of a policy sweep: none (the paper's attractor, default: the sweep studies
            the paper's metric) or geodesic (around obstacles, beyond the paper; one map per
            clearance r and goal, r following each configuration's k, beta, eps).
        guidance_resolution: Geodesic guidance: grid samples along each axis.
        guidance_metric: Geodesic guidance: the metric over it, approach (only the velocity
            towards a surface is removed; the default) or both (the paper's two-sided metric).
        retry_failed: Re-run groups that failed with an error last time.
        shard: Shard each group's configurations over all local devices (jax.sharding mesh).
    """
    from vger_jax.commands.sweep import summarize_sweep, sweep_command
    from vger_jax.policy.guidance import GuidanceConfig

    mesh = None
    if shard:
        from vger_jax.parallel import make_mesh

        mesh = make_mesh()
    report = sweep_command(
        kind,
        [g for gs in grid for g in gs],
        seeds,
        out,
        seed=seed,
        steps=steps,
        cloud=cloud,
        preset=preset,
        udf_dir=udf_dir,
        scene=scene,
        goal=goal,
        starts=starts,
        guidance=guidance,
        guidance_config=GuidanceConfig(resolution=guidance_resolution, metric_sides=guidance_metric),
        retry_failed=retry_failed,
        mesh=mesh,
    )
    print(summarize_sweep(report, out))


def view(
    run_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")],
    host: str = "127.0.0.1",
    port: int = 8080,
    open_browser: bool = False,
    resolution: int = 64,
) -> None:
    """Serves an interactive 3D page (viser) of a run folder until Ctrl-C.

    Shows what RUN_DIR holds: the fused and single-view clouds, the UDF as an iso-surface
    and a slice coloured by distance (level, axis and position on sliders), the rollouts
    (green: reached the goal clear of the surface, red: not) with start and goal markers,
    and the arm's link spheres and capsules and end-effector path on a time slider (play/pause
    button). RUN_DIR may also be a
    bare `vger fit`, `vger rollout` or `vger arm` folder. Synthetic runs are labelled on the page.

    Args:
        run_dir: Run folder, or a fit/rollout/arm folder.
        host: Address to serve on (0.0.0.0 to reach it from other machines).
        port: Port (viser takes the next free one when it is busy).
        open_browser: Also open the page in the default browser.
        resolution: UDF samples along the box's longest side, for the iso-surface.
    """
    from vger_jax.commands.view import view_command

    view_command(run_dir, host=host, port=port, open_browser=open_browser, resolution=resolution)


def export(
    kind: Annotated[Literal["mesh", "transforms", "scene"], tyro.conf.Positional, tyro.conf.arg(metavar="KIND")],
    source: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="FOLDER")],
    out: Path | None = None,
    level: float | None = None,
    resolution: int | None = None,
    html: bool = True,
) -> None:
    """Writes a file other tools open, from a folder the other commands wrote (atomically; under
    the folder's lock when it goes into a run folder).

    mesh FIT_DIR --out mesh.ply|.obj|.glb: the UDF's iso-surface {f = level} (MeshLab, Blender,
    trimesh); FIT_DIR is a `vger fit` folder or a run folder's udf/. An unsigned field has no sign
    change at the surface: the mesh is the obstacle grown by `level`.
    transforms VIDEO_DIR [--out PATH]: the video's cameras as nerfstudio's transforms.json
    (default VIDEO_DIR/transforms.json; frame paths relative to it).
    scene RUN_DIR [--out PATH.viser]: the run as a viser recording (default RUN_DIR/scene.viser)
    and, unless --no-html, a self-contained scene.html beside it that any browser opens.

    Args:
        kind: mesh, transforms or scene.
        source: FIT_DIR (mesh), VIDEO_DIR (transforms) or RUN_DIR (scene).
        out: The file to write (required for mesh).
        level: mesh: the iso level in the field's units (default: two grid spacings).
        resolution: mesh / scene: grid samples along the box's longest side (default 128 / 64).
        html: scene: also write scene.html.
    """
    from vger_jax.commands.export import export_mesh_command, export_scene_command, export_transforms_command

    if kind == "mesh":
        if out is None:
            raise ValueError("vger export mesh needs --out PATH.ply|.obj|.glb")
        info = export_mesh_command(source, out, level=level, resolution=resolution or 128)
        print(f"mesh: {info['path']}  ({info['vertices']} vertices, {info['faces']} faces, level {info['level']:.4g})")
    elif kind == "transforms":
        print(f"transforms: {export_transforms_command(source, out)}")
    else:
        info = export_scene_command(source, out, html=html, mesh_resolution=resolution or 64)
        print(
            f"scene: {info['viser']}"
            + (f"  page: {info['html']}" if info["html"] else "")
            + ("  (synthetic)" if info.get("synthetic") else "")
        )


# run and demo are dataclasses built from RunSettings, parsed by vger_jax.pipeline.command.
COMMANDS = {
    "demo": DemoCommand,
    "run": RunCommand,
    "fit": fit,
    "rollout": rollout,
    "arm": arm,
    "sweep": sweep,
    "view": view,
    "export": export,
}


def _user_errors() -> tuple[type[BaseException], ...]:
    from vger_jax.arm import ArmModelError, JointLimitError
    from vger_jax.cloud import CloudError
    from vger_jax.host.adapters import MissingPackageError
    from vger_jax.pipeline import PipelineError
    from vger_jax.storage import RunFolderBusy
    from vger_jax.udf import RunMismatchError, UDFFormatError

    return (
        ArmModelError,
        JointLimitError,
        CloudError,
        MissingPackageError,
        PipelineError,
        RunFolderBusy,
        RunMismatchError,
        UDFFormatError,
        FileNotFoundError,
        FileExistsError,
        ValueError,
        FloatingPointError,
    )


class _ConsoleHandler(logging.Handler):
    """Message-only lines: info and below to stdout, warnings and errors to stderr (the streams
    looked up at each record, so captured or redirected streams are honoured)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
            stream.write(self.format(record) + "\n")
            stream.flush()
        except Exception:  # noqa: BLE001  (logging must not raise)
            self.handleError(record)


VERBOSITY_FLAGS = {"-v": logging.DEBUG, "--verbose": logging.DEBUG, "-q": logging.WARNING, "--quiet": logging.WARNING}


def configure_logging(level: int = logging.INFO) -> logging.Logger:
    """Attaches the console handler to the ``vger_jax`` logger (once; a later call only sets
    the level): the library logs, the CLI decides what is shown."""
    logger = logging.getLogger("vger_jax")
    for handler in [h for h in logger.handlers if isinstance(h, _ConsoleHandler)]:
        logger.removeHandler(handler)
    handler = _ConsoleHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    return logger


def _verbosity(argv: list[str]) -> tuple[list[str], int]:
    """Removes the global -v/--verbose and -q/--quiet flags (before or after the subcommand)
    from argv; returns the rest and the log level (the last flag wins)."""
    level, rest = logging.INFO, []
    for i, arg in enumerate(argv):
        if arg == "--":  # what follows is positional
            rest.extend(argv[i:])
            break
        if arg in VERBOSITY_FLAGS:
            level = VERBOSITY_FLAGS[arg]
        else:
            rest.append(arg)
    return rest, level


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vger`` console script. Returns the exit status.

    Global flags, before or after the subcommand: -v/--verbose (debug lines too), -q/--quiet
    (warnings and errors only; the summaries of the commands are still printed)."""
    import vger_jax  # noqa: F401  (sets the XLA flags before jax starts)

    argv = sys.argv[1:] if argv is None else list(argv)
    argv, level = _verbosity(argv)
    configure_logging(level)
    try:
        if argv and argv[0] in ("run", "demo"):
            from vger_jax.pipeline.command import main as run_main

            print(run_main(argv[1:], demo=argv[0] == "demo"))
        else:
            tyro.extras.subcommand_cli_from_dict(
                COMMANDS, prog="vger", args=argv, description="VGER in JAX: one image to a collision-avoiding policy."
            )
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
