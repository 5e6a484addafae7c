"""The driver: runs (or resumes) every stage of one run folder, cached, under the folder's lock."""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vger_jax.layout import RunFolder
from vger_jax.pipeline import motion, stages
from vger_jax.pipeline.backends import check_real_backends, weights_of
from vger_jax.pipeline.cache import (
    FORMAT_VERSION,
    RunDirectory,
    StageOutcome,
    stage_key,
)
from vger_jax.pipeline.images import InputImage, load_image
from vger_jax.pipeline.settings import PipelineError, RunSettings
from vger_jax.storage import atomic_write_json, run_folder_lock
from vger_jax.viz.report import write_report

_LOG = logging.getLogger(__name__)

STAGES = ("input", "video", "reconstruction", "cloud", "single_view", "udf", "rollout", "arm", "report")
SYNTHETIC_NOTE = (
    "synthetic: the offline backends render and fuse a known scene; no number here is a result of "
    "Seva, DUSt3R, VGGT or DepthAnything"
)


def stage_specs(s: RunSettings, image_sha256: str | None) -> dict[str, dict]:
    """What each stage's key hashes: its own settings (its parents' keys are added by the driver)."""
    return {
        "input": {"image_sha256": image_sha256, "size": s.image_size, "scene": s.scene, "video": s.video},
        "video": {
            "backend": s.video,
            "n_frames": s.n_frames,
            "preset": s.camera_preset,
            "seed": s.seed,
            "scene": s.scene,
            "weights": weights_of(s, s.video),
        },
        "reconstruction": {
            "backend": s.fusion,
            "k": s.k_frames,
            "seed": s.seed,
            "scene": s.scene,
            "weights": weights_of(s, s.fusion),
        },
        "cloud": {"threshold": s.confidence_threshold, "percentile": s.confidence_percentile},
        "single_view": {
            "backend": s.single_view,
            "seed": s.seed,
            "scene": s.scene,
            "weights": weights_of(s, s.single_view),
        },
        "udf": {"config": s.udf.to_dict()},
        "rollout": {
            "goal": s.goal,
            "seed": s.seed,
            "scene": s.scene,
            "policy": s.to_dict()["policy"],
            "rollout": s.to_dict()["rollout"],
        },
        "arm": {"goal": s.goal, "seed": s.seed, "scene": s.scene, "arm": s.to_dict()["arm"]},
    }


PARENTS = {
    "input": (),
    "video": ("input",),
    "reconstruction": ("video",),
    "cloud": ("reconstruction",),
    "single_view": ("video",),
    "udf": ("cloud",),
    "rollout": ("udf",),
    "arm": ("udf",),
}


def _versions() -> dict:
    from importlib import metadata

    out = {"python": sys.version.split()[0]}
    for package in (
        "vger_jax",
        "jax",
        "jaxlib",
        "flax",
        "optax",
        "numpy",
        "scipy",
        "open3d",
        "open3d-cpu",
        "mujoco",
        "mujoco-mjx",
        "torch",
    ):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            continue
    return out


class Pipeline:
    """Runs the stages of one run directory: each stage's value passes in memory to the next;
    a cached stage's value is read from its folder only when a later stage needs it."""

    def __init__(
        self,
        out: str | os.PathLike,
        settings: RunSettings,
        image: str | os.PathLike | None = None,
        progress: bool = True,
        log: Callable[[str], None] | None = None,
    ):
        self.run = RunDirectory(out)
        self.folder: RunFolder = self.run.folder
        self.settings = settings
        self.image_path = None if image is None else Path(image)
        self.image: InputImage | None = None  # read once by run_all
        if self.image_path is None and settings.scene is None:
            raise PipelineError("give an IMAGE (or a synthetic --scene whose input view is rendered)")
        if self.image_path is None and settings.video != "rendered":
            raise PipelineError(f"the {settings.video} video backend needs an IMAGE")
        self.progress = progress
        self.log = _LOG.info if log is None else log  # one line per stage; the CLI shows info lines (-q hides them)
        self.outcomes: dict[str, StageOutcome] = {}
        self.values: dict[str, Any] = {}
        self.manifest = self._initial_manifest()

    # ---- values between stages

    _LOADERS: dict[str, Callable[[RunFolder], Any]] = {
        "input": lambda f: stages.load_input(f.input),
        "video": lambda f: stages.load_video(f.video),
        "reconstruction": lambda f: stages.load_reconstruction(f.reconstruction),
        "cloud": lambda f: stages.load_filtered_cloud(f.cloud),
        "udf": lambda f: stages.load_fitted_field(f.udf),
    }

    def value(self, stage: str) -> Any:
        """The value of ``stage``: in memory when it ran in this process, else read from its folder once."""
        if stage not in self.values:
            self.values[stage] = self._LOADERS[stage](self.folder)
        return self.values[stage]

    def goal(self):
        if "goal" not in self.values:
            self.values["goal"] = stages.run_goal(self.settings, lambda: self.value("cloud").cloud.points)
        return self.values["goal"]

    # ---- bookkeeping

    def _initial_manifest(self) -> dict:
        import jax

        s = self.settings
        return {
            "format_version": FORMAT_VERSION,
            "synthetic": s.synthetic,
            "synthetic_note": SYNTHETIC_NOTE if s.synthetic else None,
            "image": None if self.image_path is None else str(self.image_path),
            "backends": {"video": s.video, "fusion": s.fusion, "single_view": s.single_view},
            "settings": s.to_dict(),
            "versions": _versions(),
            "host": platform.node(),
            "device": str(jax.devices()[0]),
            "created": self.run.previous_manifest().get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
            "updated": None,
            "stages": {},
        }

    def _write_manifest(self) -> None:
        self.manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.manifest["stages"] = {
            name: {"key": o.key, "status": o.status, "seconds": round(o.seconds, 3), **o.info.get("manifest", {})}
            for name, o in self.outcomes.items()
        }
        atomic_write_json(self.folder.manifest, self.manifest)

    def _header(self, name: str) -> str:
        return f"[{STAGES.index(name) + 1}/{len(STAGES)}] {name}"

    def stage(
        self, name: str, spec: dict, compute: Callable[[], tuple[Any, dict]], *, resumable: bool = False
    ) -> StageOutcome:
        """Runs ``compute() -> (value, info)`` unless a record with the same key exists (or
        previous/ holds that key's output, which comes back)."""
        key = stage_key(
            {
                "stage": name,
                "format": FORMAT_VERSION,
                "spec": spec,
                "parents": {p: self.outcomes[p].key for p in PARENTS[name] if p in self.outcomes},
            }
        )
        record = self.run.record(name)
        folder = self.folder.stage(name)
        t0 = time.perf_counter()
        if record is not None and record.get("key") == key and folder.exists():
            outcome = StageOutcome(name, key, "cached", record.get("seconds", 0.0), record.get("info", {}))
            self.log(f"{self._header(name)}: cached ({key[:10]})")
        else:
            if record is not None:
                self.run.stash(name, record)
            restored = self.run.restore(name, key)
            if restored is not None:
                outcome = StageOutcome(name, key, "restored", restored.get("seconds", 0.0), restored.get("info", {}))
                self.log(f"{self._header(name)}: restored from previous/ ({key[:10]})")
            else:
                same_attempt = self.run.pending_key(name) == key
                if folder.exists() and not (resumable and same_attempt):
                    self.run.stash(name, None)
                self.run.mark_pending(name, key)
                self.log(f"{self._header(name)}: running" + (" (resuming)" if resumable and same_attempt else ""))
                folder.mkdir(parents=True, exist_ok=True)
                value, info = compute()
                self.values[name] = value
                seconds = time.perf_counter() - t0
                self.run.write_record(name, {"key": key, "seconds": seconds, "info": info, "spec": spec})
                self.run.clear_pending(name)
                outcome = StageOutcome(name, key, "ran", seconds, info)
        self.outcomes[name] = outcome
        self._motion(name, only_missing=outcome.status != "ran")
        self._write_manifest()
        return outcome

    def _motion(self, name: str, *, only_missing: bool) -> None:
        """The stage's motion and export files (``pipeline.motion``): all after it ran, the
        missing ones when it was cached or restored."""
        written = motion.write_stage_motion(
            self.folder,
            name,
            only_missing=only_missing,
            synthetic=self.settings.synthetic,
            value=None if only_missing else self.values.get(name),
        )
        if written:
            self.log(f"    wrote {', '.join(p.relative_to(self.folder.root).as_posix() for p in written)}")

    def skip(self, name: str, reason: str) -> None:
        record = self.run.record(name)
        if record is not None:  # a stage that is now off: keep its old output under previous/
            self.run.stash(name, record)
        self.outcomes[name] = StageOutcome(name, "", "skipped", 0.0, {"manifest": {"reason": reason}})
        self.log(f"{self._header(name)}: skipped ({reason})")
        self._write_manifest()

    # ---- the run

    def _read_image(self) -> str | None:
        """Reads the input image (a bad file fails here, before anything is written); its pixel hash."""
        if self.image_path is None:
            return None
        self.image = image = load_image(self.image_path)
        return hashlib.sha256(image.rgb.tobytes() + str(image.rgb.shape).encode()).hexdigest()

    def run_all(self) -> dict:
        image_sha256 = self._read_image()
        check_real_backends(self.settings)  # missing weights fail here, before anything is written
        with run_folder_lock(self.run.root, command="vger run"):
            return self._run_stages(stage_specs(self.settings, image_sha256))

    def _run_stages(self, specs: dict[str, dict]) -> dict:
        s, f, v = self.settings, self.folder, self.value
        self._write_manifest()
        self.stage("input", specs["input"], lambda: stages.input_stage(s, self.image, f.input))
        self.stage("video", specs["video"], lambda: stages.video_stage(s, v("input"), f.video, progress=self.progress))
        self.stage(
            "reconstruction",
            specs["reconstruction"],
            lambda: stages.reconstruction_stage(s, v("video"), f.reconstruction),
        )
        self.stage(
            "cloud",
            specs["cloud"],
            lambda: stages.cloud_stage(s, v("reconstruction"), f.cloud, source=f.reconstruction.raw),
        )
        if s.single_view != "none":
            self.stage(
                "single_view", specs["single_view"], lambda: stages.single_view_stage(s, v("video"), f.single_view)
            )
        else:
            self.skip("single_view", "no single-view baseline asked for")
        self.stage(
            "udf", specs["udf"], lambda: stages.udf_stage(s, v("cloud"), f.udf, progress=self.progress), resumable=True
        )
        self.stage(
            "rollout",
            specs["rollout"],
            lambda: stages.rollout_stage(s, v("udf"), v("cloud"), self.goal(), f.rollout, progress=self.progress),
        )
        if s.run_arm:
            self.stage(
                "arm", specs["arm"], lambda: stages.arm_stage(s, v("udf"), self.goal(), f.arm, progress=self.progress)
            )
        else:
            self.skip("arm", "not asked for (--arm)")
        self._report()
        return self.manifest

    def _report(self) -> None:
        """The report is cheap and reflects the whole run: written anew every time."""
        t0 = time.perf_counter()
        self.log(f"{self._header('report')}: writing")
        self._motion("scene", only_missing=all(o.status in ("cached", "skipped") for o in self.outcomes.values()))
        write_report(self.run.root, self.manifest)
        self.outcomes["report"] = StageOutcome(
            "report", stage_key({k: o.key for k, o in self.outcomes.items()}), "ran", time.perf_counter() - t0, {}
        )
        self._write_manifest()


def run_pipeline(
    image: str | os.PathLike | None,
    out: str | os.PathLike,
    settings: RunSettings | None = None,
    *,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Runs (or resumes) the whole pipeline into ``out``; returns the manifest.

    ``settings`` default: ``RunSettings()`` (which needs a scene for the offline backends).
    One process at a time: a second run into the same folder fails at once (``RunFolderBusy``).
    """
    settings = settings or RunSettings()
    if settings.run_arm:  # MJX's CPU flag, before the UDF fit initialises jax (vger_jax._env)
        from vger_jax._env import configure_xla_flags

        configure_xla_flags(arm=True)
    return Pipeline(out, settings, image=image, progress=progress, log=log).run_all()


def summarize_run(manifest: dict, out: str | os.PathLike) -> str:
    """A few lines for the terminal: where everything is, and the headline numbers."""
    folder = RunFolder(out)
    stages_ = manifest["stages"]
    lines = [f"run: {folder.root}" + ("  (SYNTHETIC backends)" if manifest["synthetic"] else "")]
    for name in STAGES:
        if name in stages_:
            st = stages_[name]
            where = (
                ""
                if st["status"] == "skipped"
                else f"  {folder.report}"
                if name == "report"
                else f"  {folder.stage(name)}"
            )
            lines.append(f"  {name:<15} {st['status']:<9} {st['seconds']:7.1f} s{where}")
    roll = stages_.get("rollout", {})
    if "reached_fraction" in roll:
        name = roll.get("policy", {}).get("name", "paper metric policy")
        lines.append(
            f"  rollouts ({name}): reached {100 * roll['reached_fraction']:.0f}%, collided (UDF) "
            f"{100 * roll['collision_fraction']:.0f}%"
        )
        other = roll.get("compare")
        if other:
            lines.append(
                f"  rollouts ({other['policy']['name']}, same starts): reached "
                f"{100 * other['reached_fraction']:.0f}%, collided (UDF) {100 * other['collision_fraction']:.0f}%"
            )
    if manifest.get("synthetic_note"):
        lines.append(f"  ({manifest['synthetic_note']})")
    lines.append(f"  manifest: {folder.manifest}")
    return "\n".join(lines)
