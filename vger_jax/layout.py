"""Every file and folder of every run folder, named once.

The commands write these folders, the pipeline nests them in a run folder, the report and the
viewer read them back; all of them take the names from here. Each folder is a small frozen
dataclass over its root path whose properties are the paths of its parts
(``FitFolder(out).metrics`` is ``out / "metrics.json"``); the bare file names are module
constants, for messages and file lists.

Folders (``*`` marks the file written last: its presence marks a finished run):

``vger fit`` -> ``FitFolder``::

    udf.json              the field's architecture, normalisation and params hash (UDF.save)
    udf_params.msgpack    the SIREN parameters
    training_points.npz   the normalised-back points the field was fitted to
    checkpoint/           resume state (``CheckpointFolder``: meta.json, state.msgpack, history.npz)
    fit.png               field slices with the points, loss curve
    history.csv           one row per step: step, wall_time, loss, fit, surf, eik (vger_jax.tracking)
    metrics.json *        settings, loss curve, accuracy, timings

``vger rollout`` -> ``RolloutFolder``::

    trajectories.npz      trajectories (B, T+1, 3), starts, goal, reached_step, path_length, ...
    rollout.png           trajectories over the cloud + a field slice
    vector_field.png      base vs modulated flow on that slice
    rollout_metrics.json *
    summary.json          (pipeline only) the metrics' summary + clearance against the true scene

``vger arm`` -> ``ArmFolder``::

    arm_trajectories.npz  joints, joint velocities, ee/sphere paths, clearance, ...
    arm.png               the arm along its path
    arm_metrics.json *
    placement.json        (pipeline only) where the arm's base was placed, and by which rule

``vger sweep`` -> ``SweepFolder``::

    sweep_spec.json       what the sweep is; written first
    groups/group_NNN.json one per finished shape-sharing group (resume)
    sweep.csv, sweep.png
    history.csv           one row per finished group: step (groups done), wall_time, runs, ok, run_s
    sweep.json *

``vger run`` / ``vger demo`` -> ``RunFolder``::

    input/                image.png, input.json
    video/                frames/NNN.png, video.json, cameras.npz
    reconstruction/       selected.json, raw.npz, cameras.npz, reconstruction.json
    cloud/                cloud.ply, cloud.json, point_uncertainty.npz
    single_view/          cloud.ply, single_view.json
    udf/                  a FitFolder
    rollout/              a RolloutFolder
    arm/                  an ArmFolder
    report.md, figures/   (input.png, frames.png, clouds.png, uncertainty.png)
    scene.viser, scene.html  the run as a viser recording (vger_jax.exports.scene)
    (motion and exports: video/video.mp4, video.gif, transforms.json; udf/udf_mesh.ply;
     rollout/rollout.gif; arm/arm.gif)
    manifest.json         every setting, backend, version and per-stage key/status/time
    .stages/              per stage <stage>.json (its record) and <stage>.pending
    previous/             stage folders of other settings: <stage>-<key16>/ (with .record.json)

Every folder a command writes may also hold ``LOCK_FILE`` (``vger_jax.storage.run_folder_lock``):
one process writes a folder at a time.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

# ---------------------------------------------------------------------------- any run folder

LOCK_FILE = ".vger.lock"
"""The lock file of ``vger_jax.storage.run_folder_lock`` (holder's pid and command inside)."""

# ---------------------------------------------------------------------------- vger fit

UDF_META_FILE = "udf.json"
UDF_PARAMS_FILE = "udf_params.msgpack"
UDF_GRID_FILE = "udf_grid.npz"  # the far-field distance grid of a trusted field (absent for a SIREN-only fit)
TRAINING_POINTS_FILE = "training_points.npz"
CHECKPOINT_DIR = "checkpoint"
CHECKPOINT_META_FILE = "meta.json"
CHECKPOINT_STATE_FILE = "state.msgpack"
CHECKPOINT_HISTORY_FILE = "history.npz"
FIT_METRICS_FILE = "metrics.json"
FIT_FIGURE_FILE = "fit.png"
HISTORY_FILE = "history.csv"  # vger_jax.tracking.HISTORY_FILE: a fit's steps, a sweep's finished groups
POINT_UNCERTAINTY_FILE = "point_uncertainty.npz"

# ---------------------------------------------------------------------------- vger rollout

TRAJECTORIES_FILE = "trajectories.npz"
ROLLOUT_METRICS_FILE = "rollout_metrics.json"
ROLLOUT_FIGURE_FILE = "rollout.png"
VECTOR_FIELD_FIGURE_FILE = "vector_field.png"
ROLLOUT_SUMMARY_FILE = "summary.json"
# rollout/ of a run with ``rollout.compare_policies``: the other policy on the same starts.
ROLLOUT_COMPARE_DIR = "compare"

# ---------------------------------------------------------------------------- vger arm

ARM_TRAJECTORIES_FILE = "arm_trajectories.npz"
ARM_METRICS_FILE = "arm_metrics.json"
ARM_FIGURE_FILE = "arm.png"
ARM_PLACEMENT_FILE = "placement.json"

# ---------------------------------------------------------------------------- vger sweep

SWEEP_SPEC_FILE = "sweep_spec.json"
SWEEP_GROUPS_DIR = "groups"
SWEEP_CSV_FILE = "sweep.csv"
SWEEP_JSON_FILE = "sweep.json"
SWEEP_FIGURE_FILE = "sweep.png"

# ---------------------------------------------------------------------------- vger run

MANIFEST_FILE = "manifest.json"
REPORT_FILE = "report.md"
FIGURES_DIR = "figures"
PREVIOUS_DIR = "previous"
RECORDS_DIR = ".stages"
RECORD_FILE = ".record.json"  # inside previous/<stage>-<key>/
INPUT_DIR, VIDEO_DIR, RECONSTRUCTION_DIR, CLOUD_DIR = "input", "video", "reconstruction", "cloud"
SINGLE_VIEW_DIR, UDF_DIR, ROLLOUT_DIR, ARM_DIR = "single_view", "udf", "rollout", "arm"
IMAGE_FILE = "image.png"
INPUT_INFO_FILE = "input.json"
FRAMES_DIR = "frames"
VIDEO_INFO_FILE = "video.json"
CAMERAS_FILE = "cameras.npz"
SELECTED_FILE = "selected.json"
RAW_RECONSTRUCTION_FILE = "raw.npz"
RECONSTRUCTION_INFO_FILE = "reconstruction.json"
CLOUD_FILE = "cloud.ply"
CLOUD_INFO_FILE = "cloud.json"
SINGLE_VIEW_INFO_FILE = "single_view.json"
# figures/ of the report
INPUT_FIGURE_FILE = "input.png"
FRAMES_FIGURE_FILE = "frames.png"
CLOUDS_FIGURE_FILE = "clouds.png"
UNCERTAINTY_FIGURE_FILE = "uncertainty.png"
# motion and exports (vger_jax.pipeline.motion): written with their stage, rewritten when deleted
VIDEO_MP4_FILE = "video.mp4"  # in video/: the generated frames as a video
VIDEO_GIF_FILE = "video.gif"
TRANSFORMS_FILE = "transforms.json"  # in video/: nerfstudio cameras of the frames
UDF_MESH_FILE = "udf_mesh.ply"  # in udf/: the field's iso-surface
ROLLOUT_ANIMATION_FILE = "rollout.gif"  # in rollout/: the trajectories growing over time
ARM_ANIMATION_FILE = "arm.gif"  # in arm/: the arm moving, link spheres coloured by clearance
SCENE_FILE = "scene.viser"  # in the run folder: the viser recording (and scene.html, self-contained)
SCENE_HTML_FILE = "scene.html"


def frame_name(index: int) -> str:
    """The file name of video frame ``index`` in ``video/frames/``."""
    return f"{index:03d}.png"


def group_file_name(index: int) -> str:
    """The file name of a sweep's finished group ``index`` in ``groups/``."""
    return f"group_{index:03d}.json"


@dataclasses.dataclass(frozen=True)
class _Folder:
    root: Path

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    @property
    def lock(self) -> Path:
        return self.root / LOCK_FILE


@dataclasses.dataclass(frozen=True, init=False)
class CheckpointFolder(_Folder):
    """``checkpoint/`` of a fit: the train state and loss history (meta.json written last)."""

    @property
    def meta(self) -> Path:
        return self.root / CHECKPOINT_META_FILE

    @property
    def state(self) -> Path:
        return self.root / CHECKPOINT_STATE_FILE

    @property
    def history(self) -> Path:
        return self.root / CHECKPOINT_HISTORY_FILE


@dataclasses.dataclass(frozen=True, init=False)
class FitFolder(_Folder):
    """A ``vger fit`` folder (and ``udf/`` of a run folder)."""

    @property
    def udf_meta(self) -> Path:
        return self.root / UDF_META_FILE

    @property
    def params(self) -> Path:
        return self.root / UDF_PARAMS_FILE

    @property
    def points(self) -> Path:
        return self.root / TRAINING_POINTS_FILE

    @property
    def checkpoint(self) -> CheckpointFolder:
        return CheckpointFolder(self.root / CHECKPOINT_DIR)

    @property
    def metrics(self) -> Path:
        return self.root / FIT_METRICS_FILE

    @property
    def figure(self) -> Path:
        return self.root / FIT_FIGURE_FILE

    @property
    def point_uncertainty(self) -> Path:
        return self.root / POINT_UNCERTAINTY_FILE

    @property
    def history(self) -> Path:
        return self.root / HISTORY_FILE

    @property
    def mesh(self) -> Path:
        return self.root / UDF_MESH_FILE

    FILES = (
        UDF_META_FILE,
        UDF_PARAMS_FILE,
        UDF_GRID_FILE,
        TRAINING_POINTS_FILE,
        FIT_METRICS_FILE,
        FIT_FIGURE_FILE,
        CHECKPOINT_DIR + "/",
        HISTORY_FILE,
    )


@dataclasses.dataclass(frozen=True, init=False)
class RolloutFolder(_Folder):
    """A ``vger rollout`` folder (and ``rollout/`` of a run folder)."""

    @property
    def trajectories(self) -> Path:
        return self.root / TRAJECTORIES_FILE

    @property
    def metrics(self) -> Path:
        return self.root / ROLLOUT_METRICS_FILE

    @property
    def figure(self) -> Path:
        return self.root / ROLLOUT_FIGURE_FILE

    @property
    def vector_field_figure(self) -> Path:
        return self.root / VECTOR_FIELD_FIGURE_FILE

    @property
    def summary(self) -> Path:
        return self.root / ROLLOUT_SUMMARY_FILE

    @property
    def compare(self) -> RolloutFolder:
        """The other policy's rollouts on the same starts (``rollout.compare_policies``)."""
        return RolloutFolder(self.root / ROLLOUT_COMPARE_DIR)

    @property
    def animation(self) -> Path:
        return self.root / ROLLOUT_ANIMATION_FILE

    FILES = (TRAJECTORIES_FILE, ROLLOUT_METRICS_FILE, ROLLOUT_FIGURE_FILE, VECTOR_FIELD_FIGURE_FILE)


@dataclasses.dataclass(frozen=True, init=False)
class ArmFolder(_Folder):
    """A ``vger arm`` folder (and ``arm/`` of a run folder)."""

    @property
    def trajectories(self) -> Path:
        return self.root / ARM_TRAJECTORIES_FILE

    @property
    def metrics(self) -> Path:
        return self.root / ARM_METRICS_FILE

    @property
    def figure(self) -> Path:
        return self.root / ARM_FIGURE_FILE

    @property
    def placement(self) -> Path:
        return self.root / ARM_PLACEMENT_FILE

    @property
    def animation(self) -> Path:
        return self.root / ARM_ANIMATION_FILE

    FILES = (ARM_TRAJECTORIES_FILE, ARM_METRICS_FILE, ARM_FIGURE_FILE)


@dataclasses.dataclass(frozen=True, init=False)
class SweepFolder(_Folder):
    """A ``vger sweep`` folder."""

    @property
    def spec(self) -> Path:
        return self.root / SWEEP_SPEC_FILE

    @property
    def groups(self) -> Path:
        return self.root / SWEEP_GROUPS_DIR

    def group(self, index: int) -> Path:
        return self.groups / group_file_name(index)

    @property
    def csv(self) -> Path:
        return self.root / SWEEP_CSV_FILE

    @property
    def json(self) -> Path:
        return self.root / SWEEP_JSON_FILE

    @property
    def figure(self) -> Path:
        return self.root / SWEEP_FIGURE_FILE

    @property
    def history(self) -> Path:
        return self.root / HISTORY_FILE

    FILES = (SWEEP_SPEC_FILE, SWEEP_GROUPS_DIR + "/", SWEEP_CSV_FILE, SWEEP_FIGURE_FILE, SWEEP_JSON_FILE, HISTORY_FILE)


@dataclasses.dataclass(frozen=True, init=False)
class InputFolder(_Folder):
    """``input/`` of a run folder: the input image as the pipeline uses it."""

    @property
    def image(self) -> Path:
        return self.root / IMAGE_FILE

    @property
    def info(self) -> Path:
        return self.root / INPUT_INFO_FILE


@dataclasses.dataclass(frozen=True, init=False)
class VideoFolder(_Folder):
    """``video/`` of a run folder: the generated frames and the requested cameras."""

    @property
    def frames(self) -> Path:
        return self.root / FRAMES_DIR

    def frame(self, name_or_index: str | int) -> Path:
        name = frame_name(name_or_index) if isinstance(name_or_index, int) else name_or_index
        return self.frames / name

    @property
    def info(self) -> Path:
        return self.root / VIDEO_INFO_FILE

    @property
    def cameras(self) -> Path:
        return self.root / CAMERAS_FILE

    @property
    def mp4(self) -> Path:
        return self.root / VIDEO_MP4_FILE

    @property
    def gif(self) -> Path:
        return self.root / VIDEO_GIF_FILE

    @property
    def transforms(self) -> Path:
        return self.root / TRANSFORMS_FILE


@dataclasses.dataclass(frozen=True, init=False)
class ReconstructionFolder(_Folder):
    """``reconstruction/`` of a run folder: the raw reconstruction of the K selected frames."""

    @property
    def selected(self) -> Path:
        return self.root / SELECTED_FILE

    @property
    def raw(self) -> Path:
        return self.root / RAW_RECONSTRUCTION_FILE

    @property
    def cameras(self) -> Path:
        return self.root / CAMERAS_FILE

    @property
    def info(self) -> Path:
        return self.root / RECONSTRUCTION_INFO_FILE


@dataclasses.dataclass(frozen=True, init=False)
class CloudFolder(_Folder):
    """``cloud/`` (fused, confidence-filtered) or ``single_view/`` (baseline) of a run folder."""

    @property
    def cloud(self) -> Path:
        return self.root / CLOUD_FILE

    @property
    def info(self) -> Path:
        return self.root / CLOUD_INFO_FILE

    @property
    def single_view_info(self) -> Path:
        return self.root / SINGLE_VIEW_INFO_FILE

    @property
    def point_uncertainty(self) -> Path:
        return self.root / POINT_UNCERTAINTY_FILE


@dataclasses.dataclass(frozen=True, init=False)
class FiguresFolder(_Folder):
    """``figures/`` of a run folder: the report's run-level figures."""

    @property
    def input(self) -> Path:
        return self.root / INPUT_FIGURE_FILE

    @property
    def frames(self) -> Path:
        return self.root / FRAMES_FIGURE_FILE

    @property
    def clouds(self) -> Path:
        return self.root / CLOUDS_FIGURE_FILE

    @property
    def uncertainty(self) -> Path:
        return self.root / UNCERTAINTY_FIGURE_FILE


STAGE_DIRS = (INPUT_DIR, VIDEO_DIR, RECONSTRUCTION_DIR, CLOUD_DIR, SINGLE_VIEW_DIR, UDF_DIR, ROLLOUT_DIR, ARM_DIR)


@dataclasses.dataclass(frozen=True, init=False)
class RunFolder(_Folder):
    """A ``vger run`` / ``vger demo`` folder: one subfolder per stage (see the module docstring)."""

    def stage(self, name: str) -> Path:
        """The folder of stage ``name`` (one of ``STAGE_DIRS``)."""
        if name not in STAGE_DIRS:
            raise ValueError(f"unknown stage {name!r}; stages with a folder: {', '.join(STAGE_DIRS)}")
        return self.root / name

    @property
    def input(self) -> InputFolder:
        return InputFolder(self.root / INPUT_DIR)

    @property
    def video(self) -> VideoFolder:
        return VideoFolder(self.root / VIDEO_DIR)

    @property
    def reconstruction(self) -> ReconstructionFolder:
        return ReconstructionFolder(self.root / RECONSTRUCTION_DIR)

    @property
    def cloud(self) -> CloudFolder:
        return CloudFolder(self.root / CLOUD_DIR)

    @property
    def single_view(self) -> CloudFolder:
        return CloudFolder(self.root / SINGLE_VIEW_DIR)

    @property
    def udf(self) -> FitFolder:
        return FitFolder(self.root / UDF_DIR)

    @property
    def rollout(self) -> RolloutFolder:
        return RolloutFolder(self.root / ROLLOUT_DIR)

    @property
    def arm(self) -> ArmFolder:
        return ArmFolder(self.root / ARM_DIR)

    @property
    def report(self) -> Path:
        return self.root / REPORT_FILE

    @property
    def figures(self) -> FiguresFolder:
        return FiguresFolder(self.root / FIGURES_DIR)

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST_FILE

    @property
    def records(self) -> Path:
        return self.root / RECORDS_DIR

    def record(self, stage: str) -> Path:
        return self.records / f"{stage}.json"

    def pending(self, stage: str) -> Path:
        return self.records / f"{stage}.pending"

    @property
    def previous(self) -> Path:
        return self.root / PREVIOUS_DIR

    def previous_stage(self, stage: str, key: str) -> Path:
        """Where a stage's output of other settings is kept: previous/<stage>-<key[:16]>/."""
        return self.previous / f"{stage}-{key[:16]}"

    @property
    def scene(self) -> Path:
        return self.root / SCENE_FILE

    @property
    def scene_html(self) -> Path:
        return self.root / SCENE_HTML_FILE


__all__ = [name for name in dir() if not name.startswith("_") and (name.isupper() or name.endswith("Folder"))] + [
    "frame_name",
    "group_file_name",
]
