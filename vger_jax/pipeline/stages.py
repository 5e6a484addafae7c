"""The stages of a run: each computes from the values of the stages before it and writes its folder.

Every stage is a pair: ``<stage>_stage(settings, *parent values, folder)`` computes (calling
the stage packages' functions), writes its folder and returns ``(value, info)``; and, for a
stage whose output a later stage needs, ``load_<stage>(folder)`` reads that value back when the
stage was cached. Values pass in memory from stage to stage: the rollout gets the fitted field,
not the UDF folder, and nothing a stage writes is read back by the run that wrote it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.arm.drive import arm_starts, compute_arm_rollouts
from vger_jax.arm.evaluate import place_base
from vger_jax.arm.model import check_configuration, load_arm, yaw_quat
from vger_jax.cloud import load_cloud, save_cloud
from vger_jax.commands.arm import arm_metrics, render_arm_figure, write_arm_folder
from vger_jax.commands.fit import fit_history, fit_metrics, fit_progress, render_fit_figure, write_fit_folder
from vger_jax.commands.rollout import (
    guidance_box,
    render_rollout_figures,
    rollout_metrics,
    write_rollout_folder,
)
from vger_jax.host.interface import (
    Cameras,
    Reconstruction,
    Video,
    filter_by_confidence,
    subsample_frames,
    uniform_frame_indices,
)
from vger_jax.layout import (
    CLOUD_DIR,
    CLOUD_FILE,
    UDF_DIR,
    ArmFolder,
    CloudFolder,
    FitFolder,
    InputFolder,
    ReconstructionFolder,
    RolloutFolder,
    VideoFolder,
    frame_name,
)
from vger_jax.pipeline.backends import (
    input_camera,
    make_reconstructor,
    make_video_generator,
    scene_of,
    video_trajectory,
)
from vger_jax.pipeline.images import InputImage, resize_image
from vger_jax.pipeline.settings import PipelineError, RunSettings
from vger_jax.policy.evaluation import RolloutOutcome, compute_rollouts
from vger_jax.policy.starts import sample_starts
from vger_jax.progress import progress_bar
from vger_jax.scenes import render_views
from vger_jax.storage import (
    atomic_directory,
    atomic_save_npz,
    atomic_write_bytes,
    atomic_write_json,
    png_bytes,
    read_png,
)
from vger_jax.udf import fit_udf
from vger_jax.udf.model import load_udf_and_points
from vger_jax.uncertainty import (
    UncertaintyConfig,
    load_point_uncertainty,
    point_uncertainty,
    save_point_uncertainty,
    uncertainty_aware_field,
)

# Random rollout starts keep these fractions of the box's longest side from the surfaces and
# from the goal.
START_CLEARANCE_FRACTION = 0.05
START_GOAL_FRACTION = 0.2


# --------------------------------------------------------------------------- input, video


def input_stage(settings: RunSettings, image: InputImage | None, folder: InputFolder) -> tuple[np.ndarray, dict]:
    """The input view (H, W, 3) uint8: the given image (resized for the offline renderer) or
    the scene's rendered input view. Writes image.png and input.json."""
    s = settings
    notes: list[str] = []
    if image is None:
        camera = input_camera(s, s.image_size, s.image_size)
        rgb = np.asarray(render_views(scene_of(s), camera).rgb[0])
        source = f"render of scene {s.scene}'s input view (synthetic)"
    else:
        rgb, source, notes = image.rgb, image.source, list(image.notes)
        if s.video == "rendered":
            rgb, note = resize_image(rgb, s.image_size, s.image_size)
            if note:
                notes.append(note + " (the synthetic renderer's frame size)")
            notes.append(f"the rendered (synthetic) video renders scene {s.scene}; this image only replaces frame 0")
    atomic_write_bytes(folder.image, png_bytes(rgb))
    info = {"source": source, "shape": list(rgb.shape), "notes": notes}
    atomic_write_json(folder.info, info)
    return rgb, {**info, "manifest": {"notes": notes}}


def load_input(folder: InputFolder) -> np.ndarray:
    return read_png(folder.image)


def video_stage(settings: RunSettings, image: np.ndarray, folder: VideoFolder, *, progress: bool = False):
    """The generated ``Video`` along the requested camera path (frame 0: the input view).
    Writes frames/NNN.png, cameras.npz and video.json."""
    s = settings
    height, width = image.shape[:2]
    video = make_video_generator(s).generate(image, video_trajectory(s, width, height), seed=s.seed)
    names = write_video(folder, video, progress=progress)
    info = {
        "source": video.source,
        "synthetic": bool(video.synthetic),
        "frames": names,
        "size": [video.width, video.height],
    }
    atomic_write_json(folder.info, info)
    return video, {
        **info,
        "manifest": {"source": video.source, "synthetic": bool(video.synthetic), "frames": len(names)},
    }


def write_video(folder: VideoFolder, video, *, progress: bool = False) -> list[str]:
    from tqdm.auto import tqdm

    names = [frame_name(i) for i in range(len(video))]
    with atomic_directory(folder.frames) as tmp:
        for name, frame in tqdm(
            list(zip(names, video.frames)), desc="    writing frames", disable=not progress, leave=False
        ):
            (Path(tmp) / name).write_bytes(png_bytes(frame))
    if video.cameras is not None:
        save_cameras(folder.cameras, video.cameras)
    return names


def load_video(folder: VideoFolder):
    """The ``Video`` a video stage wrote (frames from PNG, the requested cameras)."""
    meta = json.loads(folder.info.read_text())
    frames = np.stack([read_png(folder.frame(name)) for name in meta["frames"]])
    cameras = load_cameras(folder.cameras) if folder.cameras.is_file() else None
    return Video(frames=frames, cameras=cameras, synthetic=meta["synthetic"], source=meta["source"])


def save_cameras(path: Path, cameras) -> None:
    atomic_save_npz(
        path,
        K=np.asarray(cameras.K),
        c2w=np.asarray(cameras.c2w),
        width=np.asarray(cameras.width),
        height=np.asarray(cameras.height),
    )


def load_cameras(path: Path):
    with np.load(path) as z:
        return Cameras(K=z["K"], c2w=z["c2w"], width=int(z["width"]), height=int(z["height"]))


# --------------------------------------------------------------------------- reconstruction, clouds


def reconstruction_stage(settings: RunSettings, video, folder: ReconstructionFolder):
    """The reconstructor's ``Reconstruction`` of K frames of ``video`` (uniform, frame 0 kept).
    Writes selected.json, cameras.npz, raw.npz and reconstruction.json."""
    s = settings
    indices = uniform_frame_indices(len(video), s.k_frames)
    recon = make_reconstructor(s.fusion, s).reconstruct(subsample_frames(video, s.k_frames))
    atomic_write_json(folder.selected, {"indices": indices.tolist()})
    if recon.cameras is not None:
        save_cameras(folder.cameras, recon.cameras)
    atomic_save_npz(folder.raw, **_reconstruction_arrays(recon))
    info = {
        "source": recon.source,
        "synthetic": bool(recon.synthetic),
        "n_points": len(recon),
        "confidence_kind": recon.confidence_kind,
        "frames": indices.tolist(),
    }
    atomic_write_json(folder.info, info)
    return recon, {
        **info,
        "manifest": {"source": recon.source, "synthetic": bool(recon.synthetic), "n_points": len(recon)},
    }


def _reconstruction_arrays(recon) -> dict:
    arrays = {
        "points": np.asarray(recon.points, np.float32),
        "confidence": np.asarray(recon.confidence, np.float32),
        "frame_index": np.asarray(recon.frame_index),
        "confidence_kind": np.asarray(recon.confidence_kind),
    }
    if recon.colors is not None:
        arrays["colors"] = np.asarray(recon.colors, np.uint8)
    return arrays


def load_reconstruction(folder: ReconstructionFolder):
    """The ``Reconstruction`` a reconstruction stage wrote (raw.npz + reconstruction.json)."""
    meta = json.loads(folder.info.read_text())
    with np.load(folder.raw) as z:
        arrays = {k: z[k] for k in z.files}
    cameras = load_cameras(folder.cameras) if folder.cameras.is_file() else None
    return Reconstruction(
        points=arrays["points"],
        colors=arrays.get("colors"),
        confidence=arrays["confidence"],
        confidence_kind=str(arrays["confidence_kind"]),
        frame_index=arrays["frame_index"],
        cameras=cameras,
        synthetic=meta["synthetic"],
        source=meta["source"],
    )


@dataclasses.dataclass(frozen=True)
class FilteredCloud:
    """The cloud stage's value: the confidence-filtered cloud and its per-point uncertainty."""

    cloud: Any  # PointCloud
    uncertainty: np.ndarray  # (N,) in [0, 1], one per point of ``cloud``
    synthetic: bool


def filter_cloud(settings: RunSettings, recon) -> tuple[FilteredCloud, dict]:
    """Compute only: the confidence filter and the per-point uncertainty."""
    s = settings
    kept = filter_by_confidence(recon, threshold=s.confidence_threshold, percentile=s.confidence_percentile)
    cloud = kept.to_point_cloud()
    u = point_uncertainty(kept)
    info = {
        "n_points_raw": len(recon),
        "n_points_kept": len(kept),
        "confidence_kind": recon.confidence_kind,
        "threshold": s.confidence_threshold,
        "percentile": s.confidence_percentile,
        "bounds": [cloud.points.min(0).tolist(), cloud.points.max(0).tolist()],
        "synthetic": bool(recon.synthetic),
        "uncertainty": {"mean": float(u.mean()), "p90": float(np.percentile(u, 90)), "max": float(u.max())},
    }
    return FilteredCloud(cloud=cloud, uncertainty=u, synthetic=bool(recon.synthetic)), info


def cloud_stage(settings: RunSettings, recon, folder: CloudFolder, source: Path):
    """The confidence-filtered cloud; writes cloud.ply, point_uncertainty.npz and cloud.json.
    ``source`` is the raw file named in an error."""
    try:
        value, info = filter_cloud(settings, recon)
    except ValueError as err:
        raise PipelineError(f"{source}: {err} (pass --confidence-threshold or --confidence-percentile)") from err
    save_point_uncertainty(
        folder.root, value.cloud.points, value.uncertainty, synthetic=value.synthetic, source=recon.source
    )
    comment = "synthetic (offline backend)" if recon.synthetic else f"reconstructed by {recon.source}"
    save_cloud(folder.cloud, value.cloud, comments=(f"vger_jax cloud: {comment}",))
    atomic_write_json(folder.info, info)
    return value, {**info, "manifest": {"n_points_kept": info["n_points_kept"], "n_points_raw": info["n_points_raw"]}}


def load_filtered_cloud(folder: CloudFolder) -> FilteredCloud:
    _, u, meta = load_point_uncertainty(folder.root)
    return FilteredCloud(cloud=load_cloud(folder.cloud), uncertainty=u, synthetic=bool(meta.get("synthetic")))


def single_view_stage(settings: RunSettings, video, folder: CloudFolder):
    """The single-view baseline: the backend's cloud of frame 0 alone. Writes cloud.ply and single_view.json."""
    first = dataclasses.replace(
        video, frames=video.frames[:1], cameras=None if video.cameras is None else video.cameras[:1], frame_numbers=None
    )
    recon = make_reconstructor(settings.single_view, settings).reconstruct(first)  # pyright: ignore[reportArgumentType]  (__post_init__ replaces a None single_view by a name)
    save_cloud(folder.cloud, recon.to_point_cloud(), comments=(f"vger_jax single-view baseline: {recon.source}",))
    info = {"source": recon.source, "synthetic": bool(recon.synthetic), "n_points": len(recon)}
    atomic_write_json(folder.single_view_info, info)
    return None, {**info, "manifest": {"source": recon.source, "n_points": len(recon)}}


# --------------------------------------------------------------------------- UDF


@dataclasses.dataclass(frozen=True)
class FittedField:
    """The UDF stage's value: the field (user units) and the points it was fitted to."""

    udf: Any  # vger_jax.udf.UDF
    points: np.ndarray  # (N, 3)


def udf_stage(settings: RunSettings, cloud: FilteredCloud, folder: FitFolder, *, progress: bool = False):
    """Fits the SIREN UDF to the filtered cloud (resuming from the folder's checkpoint/); writes
    the ``vger fit`` files with the fit command's writer."""
    config = settings.udf
    t0 = time.perf_counter()
    with fit_history(folder.root) as history:
        result = fit_udf(
            cloud.cloud,
            config,
            checkpoint_dir=folder.checkpoint.root,
            progress_fn=fit_progress() if progress else None,
            on_chunk=history.on_chunk,
        )
    metrics = fit_metrics(
        result,
        config,
        cloud=str(folder.root.parent / CLOUD_DIR / CLOUD_FILE),
        preset=settings.udf_preset,
        synthetic=cloud.synthetic,
        wall_s=time.perf_counter() - t0,
    )
    write_fit_folder(folder.root, result, render_fit_figure(result, "UDF of the run's cloud"), metrics)
    acc = metrics["accuracy"]["training_distribution"]["all"]
    value = FittedField(udf=result.udf, points=np.asarray(result.training_points))
    return value, {"manifest": {"steps": metrics["steps"], "heldout_mae": acc["mean"], "wall_s": metrics["wall_s"]}}


def load_fitted_field(folder: FitFolder) -> FittedField:
    udf, points = load_udf_and_points(folder.root)
    return FittedField(udf=udf, points=points)  # pyright: ignore[reportArgumentType]  (udf_stage saves the training points with the UDF)


# --------------------------------------------------------------------------- goal, rollout


def auto_goal(points: np.ndarray, seed: int = 0, n_candidates: int = 4096) -> np.ndarray:
    """A goal for a cloud with no task: of ``n_candidates`` random points in the cloud's box
    (shrunk by 10% on each side), the one farthest from every point (by a KD-tree)."""
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

    lo, hi = points.min(0), points.max(0)
    pad = 0.1 * (hi - lo)
    candidates = np.random.default_rng(seed).uniform(lo + pad, hi - pad, (n_candidates, 3))
    distance, _ = cKDTree(points.astype(np.float64)).query(candidates)
    return candidates[int(np.argmax(distance))]


def run_goal(settings: RunSettings, cloud_points: Callable[[], np.ndarray]) -> np.ndarray:
    """The goal (3,): the settings', else the scene's first task's, else ``auto_goal`` of the cloud."""
    if settings.goal is not None:
        return np.asarray(settings.goal, np.float64)
    scene = scene_of(settings)
    if scene is not None:
        return np.asarray(scene.goals[0], np.float64)
    return auto_goal(cloud_points(), seed=settings.seed)


def rollout_starts(settings: RunSettings, field, points: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(B, 3) starts: the scene task's start (when its goal is used), then ``rollout.n_starts``
    random ones clear of the surfaces in the points' box."""
    scene = scene_of(settings)
    starts = []
    if scene is not None and settings.goal is None:
        starts.append(np.asarray(scene.starts[0], np.float64))
    n = settings.rollout.n_starts
    if n:
        # The points' own box, not padded: a pad would put starts below a floor, where an
        # unsigned field cannot tell the inside of the solid from free space.
        lo, hi = np.minimum(points.min(0), goal), np.maximum(points.max(0), goal)
        size = float(np.max(hi - lo))
        starts.extend(
            sample_starts(
                field,
                n,
                lo,
                hi,
                goal=goal,
                min_clearance=START_CLEARANCE_FRACTION * size,
                min_goal_distance=START_GOAL_FRACTION * size,
                seed=settings.seed,
            )
        )
    if not starts:
        raise PipelineError("no rollout starts: set --rollout.n-starts > 0 or give a goal of a scene task")
    return np.stack(starts)


def policy_field(settings: RunSettings, fitted: FittedField, cloud: FilteredCloud | None):
    """The field the policy avoids: the UDF, or f - r*u(x) with ``rollout.uncertainty_radius`` r > 0."""
    radius = settings.rollout.uncertainty_radius
    if not radius:
        return fitted.udf
    assert cloud is not None  # the run passes the cloud whenever the radius is > 0

    return uncertainty_aware_field(
        fitted.udf,
        cloud.cloud.points,
        cloud.uncertainty,
        UncertaintyConfig(radius=float(radius)),
        scale=float(fitted.udf.scale),
    )


OTHER_POLICY = {"geodesic": "none", "none": "geodesic"}


def compute_run_rollouts(
    settings: RunSettings,
    fitted: FittedField,
    cloud: FilteredCloud | None,
    goal: np.ndarray,
    *,
    guidance: str | None = None,
    starts: np.ndarray | None = None,
    grid=None,
    progress_fn=None,
) -> RolloutOutcome:
    """Compute only: the ``RolloutOutcome`` of the run's starts (or ``starts``) towards ``goal``
    (3,) with ``rollout.guidance`` (or ``guidance``): the guided policy's grid covers the
    cloud, the goal and the starts (``grid``: reuse one of this field); closest approach
    measured against the full filtered cloud (cloud/cloud.ply) when given, else the UDF's
    training points."""
    r = settings.rollout
    if starts is None:
        starts = rollout_starts(settings, fitted.udf, fitted.points, goal)
    full = cloud.cloud.points if cloud is not None else fitted.points
    return compute_rollouts(
        policy_field(settings, fitted, cloud),
        goal,
        starts,
        config=settings.policy,
        steps=r.steps,
        dt=r.dt,
        integrator=r.integrator,
        goal_tolerance=r.goal_tolerance,
        robot_radius=r.robot_radius,
        guidance=guidance or r.guidance,
        guidance_config=r.guidance_config,
        grid=grid,
        box=guidance_box(fitted.points, goal, starts),
        cloud=full,
        progress_fn=progress_fn,
    )


def true_clearance(trajectories: np.ndarray, scene) -> dict:
    """Clearance of the rollouts (B, T+1, 3) against the scene's exact geometry (synthetic runs only)."""
    signed = scene.signed_distance(trajectories.reshape(-1, 3)).reshape(trajectories.shape[:2])
    clearance = signed.min(axis=1)
    return {
        "true_min_clearance": float(clearance.min()),
        "true_collision_fraction": float(np.mean(clearance < 0.0)),
        "true_clearance_per_trajectory": clearance.tolist(),
    }


def rollout_stage(
    settings: RunSettings,
    fitted: FittedField,
    cloud: FilteredCloud | None,
    goal: np.ndarray,
    folder: RolloutFolder,
    *,
    progress: bool = False,
):
    """Starts, rollouts and their clearance to the true scene (synthetic runs); writes the
    ``vger rollout`` files with the rollout command's writer, and summary.json. Returns the
    ``RolloutOutcome`` (the arm and the report take the values from it, not from the files)."""
    r = settings.rollout
    outcome = compute_run_rollouts(
        settings, fitted, cloud, goal, progress_fn=progress_bar("    rollouts", enabled=progress, leave=False)
    )
    start_source = ("the scene task's start and " if settings.goal is None and settings.scene else "") + (
        f"random ({r.n_starts}, seed {settings.seed})"
    )
    scene = scene_of(settings)

    def write(out: RolloutOutcome, where: RolloutFolder, title: str) -> dict:
        metrics = rollout_metrics(
            out,
            udf_dir=folder.root.parent / UDF_DIR,
            start_source=start_source,
            uncertainty_radius=r.uncertainty_radius,
        )
        summary = dict(metrics["summary"], policy=out.policy_record())
        if scene is not None:
            summary.update(true_clearance(out.trajectories, scene))
        write_rollout_folder(where.root, out, render_rollout_figures(out, points=fitted.points, title=title), metrics)
        atomic_write_json(where.summary, summary)
        return summary

    def record(summary: dict) -> dict:
        return {
            k: summary.get(k)
            for k in (
                "policy",
                "reached_fraction",
                "collision_fraction",
                "closest_cloud_approach",
                "true_collision_fraction",
            )
            if k in summary
        }

    other = None
    if r.compare_policies:
        # The other policy on the same starts, written first: rollout_metrics.json of the main
        # policy (written last) marks the stage complete.
        other = compute_run_rollouts(
            settings, fitted, cloud, goal, guidance=OTHER_POLICY[r.guidance], starts=outcome.starts
        )
        other_summary = write(other, folder.compare, f"Rollouts on the run's UDF: {other.policy_record()['name']}")
    summary = write(outcome, folder, f"Rollouts on the run's UDF: {outcome.policy_record()['name']}")
    manifest = record(summary)
    if other is not None:
        manifest["compare"] = record(other_summary)
    return outcome, {"summary": summary, "manifest": manifest}


# --------------------------------------------------------------------------- arm


def arm_placement(settings: RunSettings, goal: np.ndarray) -> tuple[np.ndarray, float]:
    """The arm's base position (3,) m and yaw (rad): ``place_base`` on the scene's exact geometry."""
    scene = scene_of(settings)
    assert scene is not None  # RunSettings refuses --arm without a synthetic --scene
    placed = place_base(load_arm(settings.arm.model), scene.field, goal)
    rotation = np.asarray(placed.base_rotation)
    return np.asarray(placed.base_position, np.float64), float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def arm_stage(
    settings: RunSettings, fitted: FittedField, goal: np.ndarray, folder: ArmFolder, *, progress: bool = False
):
    """Drives the arm towards the rollouts' goal on the fitted field (in memory); writes the
    ``vger arm`` files with the arm command's writer, and placement.json."""
    a = settings.arm
    base, yaw = arm_placement(settings, goal)
    arm = load_arm(a.model, base_position=tuple(base.tolist()), base_quat=yaw_quat(yaw))
    starts = arm_starts(arm, check_configuration(arm, arm.home), a.batch, a.q0_spread, settings.seed)
    outcome = compute_arm_rollouts(
        arm,
        fitted.udf,
        goal,
        starts,
        points=fitted.points,
        avoidance=a.control.avoidance,
        compare=a.compare,
        steps=a.steps,
        dt=a.dt,
        dynamics=a.dynamics,
        goal_tolerance=a.goal_tolerance,
        policy_config=a.policy,
        arm_config=a.control,
        name=a.model,
        guidance=a.guidance,
        guidance_config=a.guidance_config,
        progress_fn=progress_bar("    arm", enabled=progress, leave=False),
    )
    metrics = arm_metrics(
        outcome, udf_dir=folder.root.parent / UDF_DIR, model=a.model, base_position=base.tolist(), base_yaw=yaw
    )
    title = f"{a.model} on the run's UDF: {a.control.avoidance.replace('_', '-')} control, start 0 of {len(starts)}"
    write_arm_folder(folder.root, outcome, render_arm_figure(outcome, title=title), metrics)
    atomic_write_json(
        folder.placement,
        {
            "base_position": base.tolist(),
            "base_yaw": yaw,
            "rule": "vger_jax.arm.evaluate.place_base on the scene's exact geometry",
        },
    )
    return None, {
        "base_position": base.tolist(),
        "base_yaw": yaw,
        "manifest": {"base_position": base.tolist(), "base_yaw": yaw, "policy": outcome.policy_record()},
    }
