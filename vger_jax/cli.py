"""The ``vger`` command line. Each subcommand is a typed function; tyro turns its signature
and docstring into flags and help, so the two cannot drift apart."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

Preset = Literal["quick", "paper"]
DEMO_SCENE = "cabinet"


def demo(out: Path = Path("runs/demo"), preset: Optional[Preset] = None, seed: int = 0, smoke: bool = False) -> None:
    """Runs the main job end to end on the embedded default, the synthetic "cabinet" scene
    (the paper's example: reach the front of a cabinet from behind it, which the input view
    does not see): its input view, a rendered orbit video, depth fusion of K = 10 frames (and a
    single-view baseline), the UDF, policy rollouts from several starts, and the Panda arm. Writes a run
    folder (see `vger run`) with report.md and prints where everything is. Everything in it is
    synthetic and labelled so. About 3-5 minutes on a 2-core CPU; re-running resumes or reuses.

    Args:
        out: Run folder (created; a re-run with the same settings reuses finished stages).
        preset: UDF recipe; default: quick on a CPU, paper on a GPU.
        seed: Seed of every random choice.
        smoke: A seconds-scale version (tiny frames, few steps) to check an install; its numbers mean nothing.
    """
    import jax

    from vger_jax.pipeline import RunSettings, run_pipeline, summarize_run

    preset = preset or ("quick" if jax.default_backend() == "cpu" else "paper")
    make = RunSettings.smoke if smoke else RunSettings
    settings = make(scene=DEMO_SCENE, arm=True, udf_preset=preset, seed=seed)
    print(f"vger demo: synthetic scene '{DEMO_SCENE}' -> rendered video -> depth fusion -> UDF ({preset}) -> policy -> arm"
          + ("  [smoke settings]" if smoke else ""))
    manifest = run_pipeline(None, out, settings)
    print(summarize_run(manifest, out))


def run(
    image: Annotated[Optional[Path], tyro.conf.Positional, tyro.conf.arg(metavar="IMAGE")] = None,
    out: Path = Path("runs/run"),
    video: Literal["rendered", "seva"] = "rendered",
    fusion: Literal["depth-fusion", "dust3r", "vggt", "depth-anything"] = "depth-fusion",
    single_view: Optional[Literal["single-view-depth", "depth-anything", "none"]] = None,
    scene: Optional[str] = None,
    image_size: int = 256,
    n_frames: int = 21,
    camera_preset: Optional[str] = None,
    k_frames: int = 10,
    confidence_threshold: Optional[float] = None,
    confidence_percentile: Optional[float] = None,
    n_points: Optional[int] = None,
    preset: Optional[Preset] = None,
    steps: Optional[int] = None,
    far_fraction: Optional[float] = None,
    goal: Optional[tuple[float, float, float]] = None,
    n_starts: int = 16,
    rollout_steps: int = 1000,
    dt: float = 0.01,
    uncertainty_radius: float = 0.0,
    arm: bool = False,
    arm_steps: int = 600,
    seed: int = 0,
    weights: tuple[str, ...] = (),
    torch_device: str = "cuda",
) -> None:
    """Single image to policy: IMAGE -> video -> K frames -> point cloud -> UDF -> policy
    rollouts (-> arm), every stage cached in OUT (a re-run skips finished stages and resumes an
    interrupted one; changed settings re-run only what depends on them, and the old output
    moves to OUT/previous/). Writes input/, video/, reconstruction/, cloud/, single_view/,
    udf/, rollout/, arm/, report.md, figures/ and manifest.json (every setting, version,
    backend, and whether the run is synthetic).

    The real backends (seva, dust3r, vggt, depth-anything) need PyTorch, the upstream package
    and local weights (--weights NAME=PATH or the backend's environment variable; see
    docs/ADAPTERS.md). The offline ones (rendered, depth-fusion, single-view-depth) render a
    synthetic --scene and are labelled synthetic everywhere; without IMAGE they render the
    scene's input view.

    Args:
        image: Input photo (PNG/JPEG/...; grayscale and RGBA are converted). Optional with --video rendered.
        out: Run folder.
        video: Video backend: seva (Stable Virtual Camera) or rendered (synthetic).
        fusion: Reconstructor: dust3r, vggt, depth-anything (single view) or depth-fusion (synthetic).
        single_view: Single-view baseline cloud for the report (default: single-view-depth when synthetic, else none).
        scene: Synthetic scene the offline backends render (bench, garden, table, office, stone, cabinet).
        image_size: Frame side of the offline renderer, pixels.
        n_frames: Frames of the generated video (Seva: 21).
        camera_preset: Camera path (orbit, spiral, lemniscate, ...; default: the scene's, or orbit).
        k_frames: Frames given to the reconstructor (paper: 10).
        confidence_threshold: Keep points with at least this confidence (the model's units).
        confidence_percentile: Keep points above this percentile of confidence.
        n_points: Points the UDF is fitted to, |P| (default: the preset's; paper 10 000).
        preset: UDF recipe; default: quick on a CPU, paper on a GPU.
        steps: UDF optimiser steps (default: the preset's).
        far_fraction: Share of UDF queries uniform in the box (default: the preset's).
        goal: Policy goal X Y Z in the cloud's units (default: the scene's first task, else the freest point).
        n_starts: Random rollout starts (plus the scene task's start).
        rollout_steps: Rollout steps.
        dt: Rollout step size.
        uncertainty_radius: Beyond the paper: the policy avoids f - r*u(x), u the uncertainty of the
            geometry (low confidence, far from the input view); r in normalised units, 0 = the paper.
        arm: Also drive the Panda arm (synthetic scenes only: needs metres).
        arm_steps: Arm control steps.
        seed: Seed of every random choice.
        weights: Local model files, NAME=PATH (e.g. dust3r=/models/DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth),
            and NAME.OPTION=PATH for a backend's other files (seva.vae=DIR, seva.clip=FILE, dust3r.repo=DIR);
            unset ones come from the environment (VGER_SEVA_WEIGHTS, VGER_DUST3R_WEIGHTS, ...).
        torch_device: PyTorch device for the real backends.
    """
    import jax

    from vger_jax.pipeline import PipelineError, RunSettings, run_pipeline, summarize_run

    pairs = []
    for item in weights:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise PipelineError(f"--weights takes NAME=PATH, got {item!r}")
        pairs.append((name, path))
    settings = RunSettings(
        video=video, fusion=fusion, single_view=single_view, scene=scene, image_size=image_size, n_frames=n_frames,
        camera_preset=camera_preset, k_frames=k_frames, confidence_threshold=confidence_threshold,
        confidence_percentile=confidence_percentile, n_points=n_points,
        udf_preset=preset or ("quick" if jax.default_backend() == "cpu" else "paper"), udf_steps=steps,
        far_fraction=far_fraction, goal=goal, n_starts=n_starts, rollout_steps=rollout_steps, dt=dt,
        uncertainty_radius=uncertainty_radius, arm=arm,
        arm_steps=arm_steps, seed=seed, weights=tuple(pairs), torch_device=torch_device)
    manifest = run_pipeline(image, out, settings)
    print(summarize_run(manifest, out))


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
    uncertainty_radius: float = 0.0,
    uncertainty_dir: Optional[Path] = None,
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
    """
    from vger_jax.policy.command import rollout_command, summarize_rollout

    metrics = rollout_command(udf_dir, goal, out=out, start=start, random_starts=random_starts, steps=steps,
                              dt=dt, integrator=integrator, goal_tolerance=goal_tolerance, seed=seed,
                              uncertainty_radius=uncertainty_radius, uncertainty_dir=uncertainty_dir)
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
        model: Arm model: panda (7-DoF), ur5e (6-DoF), planar3, or the path of your own MJCF file (docs/ROBOTS.md).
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


def sweep(
    kind: Annotated[Literal["udf", "policy"], tyro.conf.Positional, tyro.conf.arg(metavar="KIND")],
    out: Path,
    grid: Annotated[tuple[tuple[str, ...], ...], tyro.conf.UseAppendAction, tyro.conf.arg(metavar="NAME=V1,V2")] = (),
    seeds: int = 1,
    seed: int = 0,
    steps: Optional[int] = None,
    cloud: Optional[Path] = None,
    preset: Preset = "quick",
    udf_dir: Optional[Path] = None,
    scene: Optional[str] = None,
    goal: Optional[tuple[float, float, float]] = None,
    starts: int = 32,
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
        retry_failed: Re-run groups that failed with an error last time.
        shard: Shard each group's configurations over all local devices (jax.sharding mesh).
    """
    from vger_jax.sweep.command import summarize_sweep, sweep_command

    mesh = None
    if shard:
        from vger_jax.parallel import make_mesh

        mesh = make_mesh()
    report = sweep_command(kind, [g for gs in grid for g in gs], seeds, out, seed=seed, steps=steps, cloud=cloud,
                           preset=preset, udf_dir=udf_dir, scene=scene, goal=goal, starts=starts,
                           retry_failed=retry_failed, mesh=mesh)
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
    and the arm's link spheres and end-effector path on a time slider. RUN_DIR may also be a
    bare `vger fit`, `vger rollout` or `vger arm` folder. Synthetic runs are labelled on the page.

    Args:
        run_dir: Run folder, or a fit/rollout/arm folder.
        host: Address to serve on (0.0.0.0 to reach it from other machines).
        port: Port (viser takes the next free one when it is busy).
        open_browser: Also open the page in the default browser.
        resolution: UDF samples along the box's longest side, for the iso-surface.
    """
    from vger_jax.viz.viewer import view_command

    view_command(run_dir, host=host, port=port, open_browser=open_browser, resolution=resolution)


COMMANDS = {"demo": demo, "run": run, "fit": fit, "rollout": rollout, "arm": arm, "sweep": sweep, "view": view}


def _user_errors() -> tuple[type[BaseException], ...]:
    from vger_jax.arm import ArmModelError, JointLimitError
    from vger_jax.cloud import CloudError
    from vger_jax.host.adapters import MissingPackageError
    from vger_jax.pipeline import PipelineError
    from vger_jax.udf import RunMismatchError, UDFFormatError

    return (ArmModelError, JointLimitError, CloudError, MissingPackageError, PipelineError, RunMismatchError, UDFFormatError, FileNotFoundError, FileExistsError, ValueError,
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
