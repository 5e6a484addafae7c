"""The run's motion and exports: the video as MP4 and GIF, its cameras as nerfstudio
``transforms.json``, the UDF's iso-surface mesh, the rollouts and the arm as GIFs, and the
whole run as a viser scene (``scene.viser`` + a self-contained ``scene.html``).

Each file belongs to a stage (``STAGE_FILES``) and is written from that stage's folder right
after the stage ran; when the stage is cached, only the files that are missing (deleted by
hand, or from a run of an earlier version) are written, so a re-run redoes nothing and a
deleted file comes back. The scene, which shows every stage, is written after the last stage
whenever a stage ran or it is missing. Sizes are modest on purpose (the smoke demo stays fast).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vger_jax.layout import RunFolder

VIDEO_FPS = 6  # the generated video plays at this rate (21 frames: 3.5 s)
ANIMATION_FRAMES = 30  # drawn frames of the rollout and arm GIFs
ANIMATION_FPS = 10
ANIMATION_SIZE = (360, 360)  # (width, height) pixels
MESH_RESOLUTION = 48  # grid samples along the box's longest side for udf/udf_mesh.ply
SCENE_MESH_RESOLUTION = 32  # the iso-surface inside scene.viser
SCENE_FRAMES = 30  # recorded time steps of the scene's motion


def _synthetic_tag(synthetic: bool | None) -> str:
    return " (synthetic)" if synthetic else ""


def write_video_motion(run: RunFolder, synthetic: bool | None = None) -> list[Path]:
    """video/video.mp4, video/video.gif (the frames) and video/transforms.json (their cameras)."""
    from vger_jax.exports.nerfstudio import export_video_transforms
    from vger_jax.pipeline.stages import load_video
    from vger_jax.viz.animation import write_animation

    folder = run.video
    video = load_video(folder)
    out = [
        write_animation(folder.mp4, video.frames, fps=VIDEO_FPS),
        write_animation(folder.gif, video.frames, fps=VIDEO_FPS),
    ]
    if video.cameras is not None:
        out.append(export_video_transforms(folder.root, folder.transforms))
    return out


def write_udf_mesh(run: RunFolder, synthetic: bool | None = None) -> list[Path]:
    """udf/udf_mesh.ply: the fitted field's iso-surface at its default level (two grid spacings)."""
    from vger_jax.exports.mesh import export_udf_mesh

    written = export_udf_mesh(run.udf.root, run.udf.mesh, resolution=MESH_RESOLUTION)
    return [Path(written["path"])]


def write_rollout_motion(run: RunFolder, synthetic: bool | None = None, value=None) -> list[Path]:
    """rollout/rollout.gif: the trajectories growing over time (green: reached without collision).
    value: the stage's ``RolloutOutcome`` when it ran in this process (else read from rollout/)."""
    from vger_jax.viz.animation import save_rollout_animation
    from vger_jax.viz.viewer import _load_rollout

    r = _load_rollout(run.rollout.root) if value is None else _outcome_view(value)
    points = _training_points(run)
    return [
        save_rollout_animation(
            run.rollout.animation,
            r.trajectories,
            goal=r.goal,
            success=r.success,
            points=points,
            n_frames=ANIMATION_FRAMES,
            size=ANIMATION_SIZE,
            fps=ANIMATION_FPS,
            title="Rollouts" + _synthetic_tag(synthetic),
        )
    ]


def _outcome_view(outcome):
    import types

    from vger_jax.viz.viewer import DEFAULT_ROBOT_RADIUS

    radius = float(getattr(outcome, "robot_radius", DEFAULT_ROBOT_RADIUS) or DEFAULT_ROBOT_RADIUS)
    reached = np.asarray(outcome.reached_step) >= 0
    success = reached & (np.asarray(outcome.min_distance) >= radius)
    return types.SimpleNamespace(
        trajectories=np.asarray(outcome.trajectories), goal=np.asarray(outcome.goal), success=success
    )


def write_arm_motion(run: RunFolder, synthetic: bool | None = None) -> list[Path]:
    """arm/arm.gif: the arm's first run moving, each link sphere coloured by its clearance
    field(centre) − radius in the run's UDF."""
    from vger_jax.exports.mesh import evaluate_field
    from vger_jax.udf.model import UDF
    from vger_jax.viz.animation import save_arm_animation
    from vger_jax.viz.viewer import _load_arm

    with warnings.catch_warnings():  # the model is loaded for its sphere radii only, not to be driven by MJX
        warnings.filterwarnings("ignore", message="jax initialised its backend", category=RuntimeWarning)
        a = _load_arm(run.arm.root, [])
    centres = a.sphere_paths[0]  # (T+1, S, 3)
    radii = a.sphere_radius if a.sphere_radius is not None else np.full(centres.shape[1], 0.04)
    clearance = evaluate_field(UDF.load(run.udf.root), centres).astype(np.float64) - radii[None]
    return [
        save_arm_animation(
            run.arm.animation,
            centres,
            radii,
            clearance,
            ee_path=a.ee_path[0],
            goal=a.goal,
            points=_training_points(run),
            n_frames=ANIMATION_FRAMES,
            size=ANIMATION_SIZE,
            fps=ANIMATION_FPS,
            dt=a.dt,
            title=f"{a.model or 'arm'}" + _synthetic_tag(synthetic),
        )
    ]


def _training_points(run: RunFolder):
    from vger_jax.udf.model import load_udf_and_points

    if not run.udf.udf_meta.is_file():
        return None
    return load_udf_and_points(run.udf.root)[1]


def write_scene(run: RunFolder, synthetic: bool | None = None) -> list[Path]:
    """scene.viser and scene.html of the whole run (``vger_jax.exports.export_viser_scene``)."""
    from vger_jax.exports.scene import export_viser_scene

    with warnings.catch_warnings():  # the arm model is loaded for its sphere radii only
        warnings.filterwarnings("ignore", message="jax initialised its backend", category=RuntimeWarning)
        written = export_viser_scene(
            run.root, run.scene, html=run.scene_html, frames=SCENE_FRAMES, mesh_resolution=SCENE_MESH_RESOLUTION
        )
    return [Path(written["viser"]), Path(written["html"])]


# stage -> (its files, the writer)
STAGE_FILES: dict[str, tuple[Callable[[RunFolder], list[Path]], Callable[..., list[Path]]]] = {
    "video": (
        lambda r: [r.video.mp4, r.video.gif] + ([r.video.transforms] if r.video.cameras.is_file() else []),
        write_video_motion,
    ),
    "udf": (lambda r: [r.udf.mesh], write_udf_mesh),
    "rollout": (lambda r: [r.rollout.animation], write_rollout_motion),
    "arm": (lambda r: [r.arm.animation], write_arm_motion),
    "scene": (lambda r: [r.scene, r.scene_html], write_scene),
}


def stage_motion_files(run: RunFolder, stage: str) -> list[Path]:
    """The motion/export files of ``stage`` (none for a stage without any)."""
    return STAGE_FILES[stage][0](run) if stage in STAGE_FILES else []


def write_stage_motion(
    run: RunFolder, stage: str, *, only_missing: bool, synthetic: bool | None = None, value=None
) -> list[Path]:
    """Writes ``stage``'s motion/export files (all, or with ``only_missing`` those not there);
    returns what it wrote."""
    if stage not in STAGE_FILES:
        return []
    if only_missing and all(p.is_file() for p in stage_motion_files(run, stage)):
        return []
    if stage == "rollout" and value is not None:
        return write_rollout_motion(run, synthetic, value=value)
    return STAGE_FILES[stage][1](run, synthetic)
