"""One image to a policy: every stage of VGER, each cached on disk in a run directory.

``run_pipeline(image, out, settings)`` runs

    input image -> video (VideoGenerator) -> K frames -> reconstruction (Reconstructor)
      -> confidence-filtered cloud -> UDF (SIREN fit) -> policy rollouts -> arm (optional) -> report

and writes each stage's output into its own folder of ``out`` (the layout is in the README:
``input/``, ``video/``, ``reconstruction/``, ``cloud/``, ``single_view/``, ``udf/``,
``rollout/``, ``arm/``, ``report.md`` + ``figures/``, ``manifest.json``).

Caching. A stage's *key* is the SHA-256 of its own settings and its parents' keys (the input
stage hashes the image's pixels), so a key changes exactly when something the stage depends on
changes. A stage whose key matches the record in ``.stages/<stage>.json`` is skipped. A stage
that was interrupted has no record and runs again; the UDF fit resumes from its checkpoint. When
settings change, the previous output of a stage is not deleted: it moves to
``previous/<stage>-<key>/`` and comes back (without recomputation) if those settings return.

``manifest.json`` records every setting, the backends and whether they are synthetic, the package
versions, and per stage its key, status and wall time. It is rewritten after every stage.

Backends are chosen by name. The offline ones render and fuse a known synthetic scene
(``rendered``, ``depth-fusion``, ``single-view-depth``); their outputs are labelled synthetic
everywhere. The real ones (``seva``, ``dust3r``, ``vggt``, ``depth-anything``) live in
``vger_jax.host.adapters`` and need PyTorch, the upstream package and local weights.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vger_jax.storage import atomic_directory, atomic_save_npz, atomic_write_bytes, atomic_write_json, to_json

VIDEO_BACKENDS = {"rendered": "synthetic", "seva": "real"}
FUSION_BACKENDS = {"depth-fusion": "synthetic", "single-view-depth": "synthetic", "dust3r": "real", "vggt": "real",
                   "depth-anything": "real"}
SINGLE_VIEW_BACKENDS = {"single-view-depth": "synthetic", "depth-anything": "real", "none": None}
STAGES = ("input", "video", "reconstruction", "cloud", "single_view", "udf", "rollout", "arm", "report")
MANIFEST_FILE = "manifest.json"
FORMAT_VERSION = 1
# Seva's field of view when the input image comes with no intrinsics (UPSTREAM.md).
DEFAULT_REAL_FOV_DEG = 54.0
# Distance of the look-at point in front of the input camera for real images (scene units are
# arbitrary: the reconstructor re-estimates cameras; Seva's camera_scale is 2.0).
DEFAULT_REAL_LOOK_AT_DEPTH = 2.0
# Images smaller than this (shorter side, pixels) are too small for any of the models.
MIN_IMAGE_SIDE = 32


class PipelineError(ValueError):
    """A problem with the run's input or settings (the CLI exits 2 on it)."""


# --------------------------------------------------------------------------- settings


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Every setting of a pipeline run (defaults: the paper's where it has one).

    Attributes:
      video: video backend, one of ``VIDEO_BACKENDS`` (``rendered`` is synthetic).
      fusion: reconstructor, one of ``FUSION_BACKENDS``.
      single_view: the single-view baseline cloud for the report, one of
        ``SINGLE_VIEW_BACKENDS``; default ``single-view-depth`` for a synthetic run, none for a real one.
      scene: synthetic scene name (``vger_jax.scenes.SCENE_NAMES``), required by the offline
        backends; it is the geometry they render, and the truth the report compares against.
      image_size: side of the square frames of the offline renderer (the real models resize
        to their own input sizes).
      n_frames: frames generated (Seva: 21 per pass).
      camera_preset: camera path preset (default: the scene's, or orbit for a real image).
      k_frames: frames given to the reconstructor, spread uniformly, frame 0 kept (paper: 10).
      confidence_threshold, confidence_percentile: the confidence filter (default: per kind).
      n_points, udf_preset, udf_steps, far_fraction: the UDF fit (``vger fit``'s settings;
        None: the preset's).
      udf_options: further ``UDFConfig`` fields, as (name, value) pairs.
      goal: policy goal in the cloud's units (default: the scene's first task goal; for a
        real image the free-space point farthest from the cloud in its box).
      n_starts: random starts of the rollouts (plus the scene's task start, when there is one).
      rollout_steps, dt, integrator: the rollout.
      uncertainty_radius: beyond the paper, the policy avoids f − r·u(x) with u(x) from the
        per-point uncertainty (``vger_jax.uncertainty``); r in normalised units, 0 = the paper.
      arm: also drive the Panda arm (needs metric geometry: synthetic scenes only).
      arm_steps: control steps of the arm.
      seed: seed of every random choice.
      weights: local weight paths by backend name (real backends; else their environment variable).
      torch_device: PyTorch device of the real backends.
    """

    video: str = "rendered"
    fusion: str = "depth-fusion"
    single_view: str | None = None
    scene: str | None = None
    image_size: int = 256
    n_frames: int = 21
    camera_preset: str | None = None
    k_frames: int = 10
    confidence_threshold: float | None = None
    confidence_percentile: float | None = None
    n_points: int | None = None
    udf_preset: str = "quick"
    udf_steps: int | None = None
    far_fraction: float | None = None
    udf_options: tuple[tuple[str, Any], ...] = ()
    goal: tuple[float, float, float] | None = None
    n_starts: int = 16
    rollout_steps: int = 1000
    dt: float = 0.01
    integrator: str = "rk4"
    uncertainty_radius: float = 0.0
    arm: bool = False
    arm_steps: int = 600
    seed: int = 0
    weights: tuple[tuple[str, str], ...] = ()
    torch_device: str = "cuda"

    def __post_init__(self):
        if self.video not in VIDEO_BACKENDS:
            raise PipelineError(f"unknown video backend {self.video!r}; choose one of {sorted(VIDEO_BACKENDS)}")
        if self.fusion not in FUSION_BACKENDS:
            raise PipelineError(f"unknown fusion backend {self.fusion!r}; choose one of {sorted(FUSION_BACKENDS)}")
        single_view = self.single_view
        if single_view is None:
            single_view = "single-view-depth" if self.synthetic else "none"
            object.__setattr__(self, "single_view", single_view)
        if single_view not in SINGLE_VIEW_BACKENDS:
            raise PipelineError(f"unknown single-view backend {single_view!r}; choose one of {sorted(SINGLE_VIEW_BACKENDS)}")
        synthetic_backends = [b for b in (self.video, self.fusion, single_view)
                              if {**VIDEO_BACKENDS, **FUSION_BACKENDS, **SINGLE_VIEW_BACKENDS}.get(b) == "synthetic"]
        if synthetic_backends and self.scene is None:
            raise PipelineError(f"the synthetic backend(s) {synthetic_backends} render a known scene: pass --scene "
                                f"(one of the synthetic scenes, e.g. table)")
        if self.scene is not None:
            from vger_jax.scenes import SCENE_NAMES

            if self.scene not in SCENE_NAMES:
                raise PipelineError(f"unknown scene {self.scene!r}; choose one of {list(SCENE_NAMES)}")
        for name, value, low in (("image_size", self.image_size, MIN_IMAGE_SIDE), ("n_frames", self.n_frames, 1),
                                 ("k_frames", self.k_frames, 1), ("n_points", self.n_points or 16, 16),
                                 ("n_starts", self.n_starts, 0), ("rollout_steps", self.rollout_steps, 1),
                                 ("arm_steps", self.arm_steps, 1)):
            if int(value) < low:
                raise PipelineError(f"{name} must be >= {low}, got {value}")
        if self.k_frames > self.n_frames:
            raise PipelineError(f"k_frames = {self.k_frames} exceeds n_frames = {self.n_frames}")
        if self.udf_preset not in ("quick", "paper"):
            raise PipelineError(f"udf_preset must be quick or paper, got {self.udf_preset!r}")
        if self.goal is not None and (len(self.goal) != 3 or not np.all(np.isfinite(self.goal))):
            raise PipelineError(f"goal must be 3 finite numbers, got {self.goal}")
        if self.arm and self.scene is None:
            raise PipelineError("the arm needs geometry in metres; real reconstructions have arbitrary scale. "
                                "Use --arm with a synthetic --scene only")
        if not (np.isfinite(self.uncertainty_radius) and self.uncertainty_radius >= 0):
            raise PipelineError(f"uncertainty_radius must be finite and >= 0, got {self.uncertainty_radius}")
        if self.confidence_threshold is not None and self.confidence_percentile is not None:
            raise PipelineError("give confidence_threshold or confidence_percentile, not both")
        object.__setattr__(self, "weights", tuple(sorted((str(k), str(v)) for k, v in dict(self.weights).items())))
        from vger_jax.udf import UDFConfig

        options = dict(self.udf_options)
        unknown = sorted(set(options) - set(UDFConfig.__dataclass_fields__))
        if unknown:
            raise PipelineError(f"unknown UDF option(s) {unknown}; valid: {sorted(UDFConfig.__dataclass_fields__)}")
        object.__setattr__(self, "udf_options", tuple(sorted(options.items())))

    @property
    def synthetic(self) -> bool:
        """True when any stage of the run uses an offline (synthetic) backend."""
        return VIDEO_BACKENDS[self.video] == "synthetic" or FUSION_BACKENDS[self.fusion] == "synthetic"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = dict(self.weights)
        d["udf_options"] = dict(self.udf_options)
        return d

    @classmethod
    def smoke(cls, **overrides) -> "RunSettings":
        """A seconds-scale run for tests and a first check: tiny frames, few steps; numbers mean nothing."""
        small = dict(image_size=64, n_frames=6, k_frames=3, n_points=2000, udf_steps=150, n_starts=3,
                     rollout_steps=150, arm_steps=60,
                     udf_options=(("steps_per_chunk", 50), ("checkpoint_every", 1), ("surface_batch", 1000)))
        return cls(**{**small, **overrides})


# --------------------------------------------------------------------------- images


@dataclasses.dataclass(frozen=True)
class InputImage:
    """The input image as the pipeline uses it: RGB uint8 (H, W, 3), and what was done to it."""

    rgb: np.ndarray
    source: str
    notes: tuple[str, ...] = ()


def load_image(path: str | os.PathLike) -> InputImage:
    """Reads an image file as RGB uint8. Grayscale, palette and 16-bit images are converted;
    RGBA is composited on white; each conversion is reported in ``notes`` (and warned).

    Raises PipelineError (naming the file) when it does not exist, is not an image, or is
    smaller than ``MIN_IMAGE_SIDE`` pixels on a side.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise PipelineError(f"{path}: no such image file")
    try:
        with Image.open(path) as img:
            img.load()
            mode, size = img.mode, img.size
            notes = []
            if mode in ("RGBA", "LA") or (mode == "P" and "transparency" in img.info):
                rgba = img.convert("RGBA")
                background = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
                img = Image.alpha_composite(background, rgba).convert("RGB")
                notes.append(f"converted {mode} to RGB (transparent pixels composited on white)")
            elif mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, np.float64)
                scale = 255.0 / max(float(arr.max()), 1.0)
                img = Image.fromarray(np.clip(arr * scale, 0, 255).astype(np.uint8)).convert("RGB")
                notes.append(f"converted {mode} ({'16' if '16' in mode else '32'}-bit grayscale) to 8-bit RGB")
            elif mode != "RGB":
                img = img.convert("RGB")
                notes.append(f"converted {mode} to RGB" + (" (grayscale: the three channels are equal)" if mode in ("L", "1") else ""))
            rgb = np.array(img, np.uint8)
    except UnidentifiedImageError as err:
        raise PipelineError(f"{path}: not an image file that Pillow can read ({err})") from err
    except OSError as err:
        raise PipelineError(f"{path}: cannot read the image ({err})") from err
    if min(size) < MIN_IMAGE_SIDE:
        raise PipelineError(f"{path}: image is {size[0]}x{size[1]} pixels; need at least {MIN_IMAGE_SIDE} on each side")
    for note in notes:
        warnings.warn(f"{path}: {note}", stacklevel=2)
    return InputImage(rgb=rgb, source=str(path), notes=tuple(notes))


def resize_image(rgb: np.ndarray, width: int, height: int) -> tuple[np.ndarray, str | None]:
    """``rgb`` centre-cropped to the target aspect ratio and resized (Lanczos); returns the
    image and a note saying what was done (None when nothing was)."""
    from PIL import Image

    h, w = rgb.shape[:2]
    if (w, h) == (width, height):
        return rgb, None
    target = width / height
    if abs(w / h - target) > 1e-6:
        if w / h > target:
            new_w = int(round(h * target))
            x0 = (w - new_w) // 2
            rgb = rgb[:, x0:x0 + new_w]
        else:
            new_h = int(round(w / target))
            y0 = (h - new_h) // 2
            rgb = rgb[y0:y0 + new_h]
    out = np.array(Image.fromarray(rgb).resize((width, height), Image.Resampling.LANCZOS), np.uint8)
    return out, f"centre-cropped and resized {w}x{h} to {width}x{height}"


def png_bytes(rgb: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        return np.array(img.convert("RGB"), np.uint8)


# --------------------------------------------------------------------------- stage records


def _key(material: Any) -> str:
    return hashlib.sha256(to_json(material).encode()).hexdigest()


class RunDirectory:
    """The run folder: stage folders, their records (``.stages/``), and ``previous/``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise PipelineError(f"{self.root} exists and is not a folder")
        if self.root.is_dir() and any(self.root.iterdir()) and not (self.root / MANIFEST_FILE).is_file() \
                and not (self.root / ".stages").is_dir():
            raise PipelineError(f"{self.root} already holds files that are not a vger run; choose a new or empty --out")
        self.records = self.root / ".stages"

    def record(self, stage: str) -> dict | None:
        path = self.records / f"{stage}.json"
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            return None  # an unreadable record counts as absent: the stage runs again

    def write_record(self, stage: str, record: dict) -> None:
        atomic_write_json(self.records / f"{stage}.json", record)

    def stash(self, stage: str, record: dict | None) -> None:
        """Moves the stage's folder (and record) out of the way into previous/<stage>-<key>."""
        folder = self.root / stage
        if record is None:
            if folder.exists():
                # An interrupted stage of some settings: keep its files, marked incomplete.
                target = self.root / "previous" / f"{stage}-incomplete-{time.strftime('%Y%m%d-%H%M%S')}"
                target.parent.mkdir(parents=True, exist_ok=True)
                folder.rename(target)
            return
        if folder.exists():  # a record whose folder was deleted by hand has nothing to keep
            target = self.root / "previous" / f"{stage}-{record['key'][:16]}"
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.exists():
                shutil.rmtree(target)
            folder.rename(target)
            atomic_write_json(target / ".record.json", record)
        (self.records / f"{stage}.json").unlink(missing_ok=True)

    def restore(self, stage: str, key: str) -> dict | None:
        """Brings back previous/<stage>-<key> when it holds a finished run with this key."""
        source = self.root / "previous" / f"{stage}-{key[:16]}"
        record_path = source / ".record.json"
        if not record_path.is_file():
            return None
        record = json.loads(record_path.read_text())
        if record.get("key") != key:
            return None
        record_path.unlink()
        source.rename(self.root / stage)
        self.write_record(stage, record)
        return record


@dataclasses.dataclass
class StageOutcome:
    name: str
    key: str
    status: str  # "ran", "cached", "restored", "skipped"
    seconds: float
    info: dict


# --------------------------------------------------------------------------- backends


def _scene(settings: RunSettings):
    from vger_jax.scenes import get_scene

    return None if settings.scene is None else get_scene(settings.scene)


def _weights(settings: RunSettings, backend: str) -> str | None:
    return dict(settings.weights).get(backend)


def backend_settings(settings: RunSettings, backend: str) -> dict:
    """Keyword settings of a real backend: ``weights`` from ``--weights NAME=PATH``, further
    paths from ``NAME.OPTION=PATH`` entries (e.g. ``seva.vae=DIR``, ``seva.clip=FILE``,
    ``dust3r.repo=DIR``), and the torch device."""
    out = {"weights": _weights(settings, backend), "device": settings.torch_device}
    prefix = backend + "."
    out.update({key[len(prefix):]: value for key, value in settings.weights if key.startswith(prefix)})
    return out


def make_video_generator(settings: RunSettings):
    """The ``VideoGenerator`` named by ``settings.video``."""
    if settings.video == "rendered":
        from vger_jax.host.offline import RenderedVideo

        return RenderedVideo(_scene(settings))
    from vger_jax.host import adapters

    return adapters.make_video_generator(settings.video, **backend_settings(settings, settings.video))


def make_reconstructor(name: str, settings: RunSettings):
    """The ``Reconstructor`` named ``name`` (a fusion or single-view backend)."""
    if name == "depth-fusion":
        from vger_jax.host.offline import DepthFusion

        return DepthFusion(_scene(settings), seed=settings.seed)
    if name == "single-view-depth":
        from vger_jax.host.offline import SingleViewDepth

        return SingleViewDepth(_scene(settings), seed=settings.seed)
    from vger_jax.host import adapters

    return adapters.make_reconstructor(name, **backend_settings(settings, name))


def input_camera(settings: RunSettings, width: int, height: int):
    """The camera of the input view: the scene's, or (real image) identity pose with Seva's FOV."""
    from vger_jax.host.cameras import look_at_camera

    scene = _scene(settings)
    if scene is not None:
        return scene.input_camera(width, height)
    # OpenCV convention: the camera at the origin looking down +z, image up = -y.
    return look_at_camera(np.zeros(3), np.array([0.0, 0.0, DEFAULT_REAL_LOOK_AT_DEPTH]), width, height,
                          DEFAULT_REAL_FOV_DEG, up=(0.0, -1.0, 0.0))


def video_trajectory(settings: RunSettings, width: int, height: int):
    """The requested camera path: ``n_frames`` cameras along the preset; frame 0 is the input view."""
    from vger_jax.host.cameras import camera_path

    scene = _scene(settings)
    first = input_camera(settings, width, height)
    if scene is not None:
        return scene.video_cameras(settings.n_frames, width, height, preset=settings.camera_preset)
    return camera_path(settings.camera_preset or "orbit", settings.n_frames, first,
                       np.array([0.0, 0.0, DEFAULT_REAL_LOOK_AT_DEPTH]), up=(0.0, -1.0, 0.0))


# --------------------------------------------------------------------------- the pipeline


def _versions() -> dict:
    from importlib import metadata

    out = {"python": sys.version.split()[0]}
    for package in ("vger_jax", "jax", "jaxlib", "flax", "optax", "numpy", "scipy", "open3d", "open3d-cpu", "mujoco",
                    "mujoco-mjx", "torch"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            continue
    return out


def _save_cameras(path: Path, cameras) -> None:
    atomic_save_npz(path, K=np.asarray(cameras.K), c2w=np.asarray(cameras.c2w), width=np.asarray(cameras.width),
                    height=np.asarray(cameras.height))


def _load_cameras(path: Path):
    from vger_jax.host.interface import Cameras

    with np.load(path) as z:
        return Cameras(K=z["K"], c2w=z["c2w"], width=int(z["width"]), height=int(z["height"]))


def load_video(folder: Path):
    """The ``Video`` a video stage wrote (frames from PNG, the requested cameras)."""
    from vger_jax.host.interface import Video

    meta = json.loads((folder / "video.json").read_text())
    frames = np.stack([read_png(folder / "frames" / name) for name in meta["frames"]])
    cameras = _load_cameras(folder / "cameras.npz") if (folder / "cameras.npz").is_file() else None
    return Video(frames=frames, cameras=cameras, synthetic=meta["synthetic"], source=meta["source"])


def _reconstruction_arrays(recon) -> dict:
    arrays = {"points": np.asarray(recon.points, np.float32), "confidence": np.asarray(recon.confidence, np.float32),
              "frame_index": np.asarray(recon.frame_index), "confidence_kind": np.asarray(recon.confidence_kind)}
    if recon.colors is not None:
        arrays["colors"] = np.asarray(recon.colors, np.uint8)
    return arrays


def load_reconstruction(folder: Path):
    """The ``Reconstruction`` a reconstruction stage wrote (raw.npz + reconstruction.json)."""
    from vger_jax.host.interface import Reconstruction

    meta = json.loads((folder / "reconstruction.json").read_text())
    with np.load(folder / "raw.npz") as z:
        arrays = {k: z[k] for k in z.files}
    cameras = _load_cameras(folder / "cameras.npz") if (folder / "cameras.npz").is_file() else None
    return Reconstruction(points=arrays["points"], colors=arrays.get("colors"), confidence=arrays["confidence"],
                          confidence_kind=str(arrays["confidence_kind"]), frame_index=arrays["frame_index"],
                          cameras=cameras, synthetic=meta["synthetic"], source=meta["source"])


def auto_goal(points: np.ndarray, seed: int = 0, n_candidates: int = 4096) -> np.ndarray:
    """A goal for a cloud with no task: of ``n_candidates`` random points in the cloud's box
    (shrunk by 10% on each side), the one farthest from every point (by a KD-tree)."""
    from scipy.spatial import cKDTree

    lo, hi = points.min(0), points.max(0)
    pad = 0.1 * (hi - lo)
    candidates = np.random.default_rng(seed).uniform(lo + pad, hi - pad, (n_candidates, 3))
    distance, _ = cKDTree(points.astype(np.float64)).query(candidates)
    return candidates[int(np.argmax(distance))]


class Pipeline:
    """Runs the stages of one run directory (see the module docstring)."""

    def __init__(self, out: str | os.PathLike, settings: RunSettings, image: str | os.PathLike | None = None,
                 progress: bool = True, log: Callable[[str], None] = print):
        self.run = RunDirectory(out)
        self.settings = settings
        self.image_path = None if image is None else Path(image)
        self.image: InputImage | None = None  # read once by run_all, used by the input stage
        if self.image_path is None and settings.scene is None:
            raise PipelineError("give an IMAGE (or a synthetic --scene whose input view is rendered)")
        if self.image_path is None and settings.video != "rendered":
            raise PipelineError(f"the {settings.video} video backend needs an IMAGE")
        self.progress = progress
        self.log = log
        self.outcomes: dict[str, StageOutcome] = {}
        self.manifest = self._initial_manifest()

    # ---- bookkeeping

    def _initial_manifest(self) -> dict:
        import jax

        path = self.run.root / MANIFEST_FILE
        previous = json.loads(path.read_text()) if path.is_file() else {}
        return {
            "format_version": FORMAT_VERSION,
            "synthetic": self.settings.synthetic,
            "synthetic_note": ("synthetic: the offline backends render and fuse a known scene; no number here is a "
                               "result of Seva, DUSt3R, VGGT or DepthAnything") if self.settings.synthetic else None,
            "image": None if self.image_path is None else str(self.image_path),
            "backends": {"video": self.settings.video, "fusion": self.settings.fusion,
                         "single_view": self.settings.single_view},
            "settings": self.settings.to_dict(),
            "versions": _versions(),
            "host": platform.node(),
            "device": str(jax.devices()[0]),
            "created": previous.get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
            "updated": None,
            "stages": {},
        }

    def _write_manifest(self) -> None:
        self.manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.manifest["stages"] = {
            name: {"key": o.key, "status": o.status, "seconds": round(o.seconds, 3), **o.info.get("manifest", {})}
            for name, o in self.outcomes.items()}
        atomic_write_json(self.run.root / MANIFEST_FILE, self.manifest)

    def _stage(self, name: str, spec: dict, parents: tuple[str, ...], compute: Callable[[Path], dict],
               *, resumable: bool = False) -> StageOutcome:
        """Runs ``compute(folder) -> info`` unless a record with the same key exists."""
        key = _key({"stage": name, "format": FORMAT_VERSION, "spec": spec,
                    "parents": {p: self.outcomes[p].key for p in parents if p in self.outcomes}})
        index = STAGES.index(name) + 1
        record = self.run.record(name)
        folder = self.run.root / name
        t0 = time.perf_counter()
        if record is not None and record.get("key") == key and folder.exists():
            outcome = StageOutcome(name, key, "cached", record.get("seconds", 0.0), record.get("info", {}))
            self.log(f"[{index}/{len(STAGES)}] {name}: cached ({key[:10]})")
        else:
            if record is not None:
                self.run.stash(name, record)
            restored = self.run.restore(name, key)
            if restored is not None:
                outcome = StageOutcome(name, key, "restored", restored.get("seconds", 0.0), restored.get("info", {}))
                self.log(f"[{index}/{len(STAGES)}] {name}: restored from previous/ ({key[:10]})")
            else:
                pending = self.run.records / f"{name}.pending"
                same_attempt = pending.is_file() and pending.read_text() == key
                if folder.exists() and not (resumable and same_attempt):
                    self.run.stash(name, None)
                self.run.records.mkdir(parents=True, exist_ok=True)
                pending.write_text(key)
                self.log(f"[{index}/{len(STAGES)}] {name}: running" + (" (resuming)" if resumable and same_attempt else ""))
                folder.mkdir(parents=True, exist_ok=True)
                info = compute(folder)
                seconds = time.perf_counter() - t0
                self.run.write_record(name, {"key": key, "seconds": seconds, "info": info, "spec": spec})
                pending.unlink(missing_ok=True)
                outcome = StageOutcome(name, key, "ran", seconds, info)
        self.outcomes[name] = outcome
        self._write_manifest()
        return outcome

    def _skip(self, name: str, reason: str) -> None:
        record = self.run.record(name)
        if record is not None:  # a stage that is now off: keep its old output under previous/
            self.run.stash(name, record)
        self.outcomes[name] = StageOutcome(name, "", "skipped", 0.0, {"manifest": {"reason": reason}})
        self.log(f"[{STAGES.index(name) + 1}/{len(STAGES)}] {name}: skipped ({reason})")
        self._write_manifest()

    # ---- stages

    def _input(self, folder: Path) -> dict:
        s = self.settings
        notes: list[str] = []
        if self.image_path is None:
            from vger_jax.scenes import render_views

            camera = input_camera(s, s.image_size, s.image_size)
            rgb = np.asarray(render_views(_scene(s), camera).rgb[0])
            source = f"render of scene {s.scene}'s input view (synthetic)"
        else:
            image = self.image or load_image(self.image_path)
            rgb, source, notes = image.rgb, image.source, list(image.notes)
            if s.video == "rendered":
                rgb, note = resize_image(rgb, s.image_size, s.image_size)
                if note:
                    notes.append(note + " (the synthetic renderer's frame size)")
                notes.append(f"the rendered (synthetic) video renders scene {s.scene}; this image only replaces frame 0")
        atomic_write_bytes(folder / "image.png", png_bytes(rgb))
        info = {"source": source, "shape": list(rgb.shape), "notes": notes}
        atomic_write_json(folder / "input.json", info)
        for note in notes:
            self.log(f"    note: {note}")
        return {**info, "manifest": {"notes": notes}}

    def _video(self, folder: Path) -> dict:
        from tqdm.auto import tqdm

        s = self.settings
        image = read_png(self.run.root / "input" / "image.png")
        height, width = image.shape[:2]
        trajectory = video_trajectory(s, width, height)
        generator = make_video_generator(s)
        video = generator.generate(image, trajectory, seed=s.seed)
        names = [f"{i:03d}.png" for i in range(len(video))]
        with atomic_directory(folder / "frames") as tmp:
            for name, frame in tqdm(list(zip(names, video.frames)), desc="    writing frames", disable=not self.progress,
                                    leave=False):
                (Path(tmp) / name).write_bytes(png_bytes(frame))
        if video.cameras is not None:
            _save_cameras(folder / "cameras.npz", video.cameras)
        info = {"source": video.source, "synthetic": bool(video.synthetic), "frames": names,
                "size": [video.width, video.height]}
        atomic_write_json(folder / "video.json", info)
        return {**info, "manifest": {"source": video.source, "synthetic": bool(video.synthetic), "frames": len(names)}}

    def _reconstruction(self, folder: Path) -> dict:
        from vger_jax.host.interface import subsample_frames, uniform_frame_indices

        s = self.settings
        video = load_video(self.run.root / "video")
        indices = uniform_frame_indices(len(video), s.k_frames)
        selected = subsample_frames(video, s.k_frames)
        recon = make_reconstructor(s.fusion, s).reconstruct(selected)
        atomic_write_json(folder / "selected.json", {"indices": indices.tolist()})
        if recon.cameras is not None:
            _save_cameras(folder / "cameras.npz", recon.cameras)
        atomic_save_npz(folder / "raw.npz", **_reconstruction_arrays(recon))
        info = {"source": recon.source, "synthetic": bool(recon.synthetic), "n_points": len(recon),
                "confidence_kind": recon.confidence_kind, "frames": indices.tolist()}
        atomic_write_json(folder / "reconstruction.json", info)
        return {**info, "manifest": {"source": recon.source, "synthetic": bool(recon.synthetic), "n_points": len(recon)}}

    def _cloud(self, folder: Path) -> dict:
        from vger_jax.cloud import save_cloud
        from vger_jax.host.interface import filter_by_confidence

        s = self.settings
        recon = load_reconstruction(self.run.root / "reconstruction")
        try:
            kept = filter_by_confidence(recon, threshold=s.confidence_threshold, percentile=s.confidence_percentile)
        except ValueError as err:
            raise PipelineError(f"{self.run.root / 'reconstruction' / 'raw.npz'}: {err} "
                                "(pass --confidence-threshold or --confidence-percentile)") from err
        cloud = kept.to_point_cloud()
        from vger_jax.uncertainty import point_uncertainty, save_point_uncertainty

        u = point_uncertainty(kept)
        save_point_uncertainty(folder, kept.points, u, synthetic=kept.synthetic, source=kept.source)
        comment = "synthetic (offline backend)" if recon.synthetic else f"reconstructed by {recon.source}"
        save_cloud(folder / "cloud.ply", cloud, comments=(f"vger_jax cloud: {comment}",))
        info = {"n_points_raw": len(recon), "n_points_kept": len(kept), "confidence_kind": recon.confidence_kind,
                "threshold": s.confidence_threshold, "percentile": s.confidence_percentile,
                "bounds": [cloud.points.min(0).tolist(), cloud.points.max(0).tolist()], "synthetic": bool(recon.synthetic),
                "uncertainty": {"mean": float(u.mean()), "p90": float(np.percentile(u, 90)), "max": float(u.max())}}
        atomic_write_json(folder / "cloud.json", info)
        self.log(f"    kept {len(kept)} of {len(recon)} points ({recon.confidence_kind} confidence)")
        return {**info, "manifest": {"n_points_kept": len(kept), "n_points_raw": len(recon)}}

    def _single_view(self, folder: Path) -> dict:
        from vger_jax.cloud import save_cloud

        s = self.settings
        video = load_video(self.run.root / "video")
        first = dataclasses.replace(video, frames=video.frames[:1],
                                    cameras=None if video.cameras is None else video.cameras[:1],
                                    frame_numbers=None)
        recon = make_reconstructor(s.single_view, s).reconstruct(first)
        cloud = recon.to_point_cloud()
        save_cloud(folder / "cloud.ply", cloud, comments=(f"vger_jax single-view baseline: {recon.source}",))
        info = {"source": recon.source, "synthetic": bool(recon.synthetic), "n_points": len(recon)}
        atomic_write_json(folder / "single_view.json", info)
        return {**info, "manifest": {"source": recon.source, "n_points": len(recon)}}

    def _udf(self, folder: Path) -> dict:
        from vger_jax.udf.command import fit_command

        s = self.settings
        overrides = dict(s.udf_options)
        if s.n_points is not None:
            overrides["n_points"] = s.n_points
        if s.far_fraction is not None:
            overrides["far_fraction"] = s.far_fraction
        metrics = fit_command(self.run.root / "cloud" / "cloud.ply", folder, preset=s.udf_preset, steps=s.udf_steps,
                              seed=s.seed, progress=self.progress, **overrides)
        acc = metrics["accuracy"]["training_distribution"]["all"]
        return {"manifest": {"steps": metrics["steps"], "heldout_mae": acc["mean"], "wall_s": metrics["wall_s"]}}

    def goal(self) -> np.ndarray:
        s = self.settings
        if s.goal is not None:
            return np.asarray(s.goal, np.float64)
        scene = _scene(s)
        if scene is not None:
            return np.asarray(scene.goals[0], np.float64)
        from vger_jax.cloud import load_cloud

        return auto_goal(load_cloud(self.run.root / "cloud" / "cloud.ply").points, seed=s.seed)

    def _rollout(self, folder: Path) -> dict:
        from vger_jax.policy.command import rollout_command, sample_starts

        s = self.settings
        goal = self.goal()
        scene = _scene(s)
        starts = []
        if scene is not None and s.goal is None:
            starts.append(np.asarray(scene.starts[0], np.float64))
        if s.n_starts:
            from vger_jax.udf.model import load_udf_and_points

            field, points = load_udf_and_points(self.run.root / "udf")
            # The points' own box, not padded: a pad would put starts below a floor, where an
            # unsigned field cannot tell the inside of the solid from free space.
            lo, hi = np.minimum(points.min(0), goal), np.maximum(points.max(0), goal)
            starts.extend(sample_starts(field, s.n_starts, lo, hi, goal=goal, min_clearance=0.05 * float(np.max(hi - lo)),
                                        min_goal_distance=0.2 * float(np.max(hi - lo)), seed=s.seed))
        if not starts:
            raise PipelineError("no rollout starts: set n_starts > 0 or give a goal of a scene task")
        metrics = rollout_command(self.run.root / "udf", goal, out=folder, start=np.stack(starts), steps=s.rollout_steps,
                                  dt=s.dt, integrator=s.integrator, seed=s.seed, uncertainty_radius=s.uncertainty_radius,
                                  uncertainty_dir=self.run.root / "cloud")
        summary = dict(metrics["summary"])
        if scene is not None:
            summary.update(self._true_geometry(folder, scene))
        atomic_write_json(folder / "summary.json", summary)
        return {"summary": summary, "manifest": {"reached_fraction": summary["reached_fraction"],
                                                 "collision_fraction": summary["collision_fraction"]}}

    @staticmethod
    def _true_geometry(folder: Path, scene) -> dict:
        """Clearance of the rollouts against the scene's exact geometry (synthetic runs only)."""
        with np.load(folder / "trajectories.npz") as z:
            traj = z["trajectories"]
        signed = scene.signed_distance(traj.reshape(-1, 3)).reshape(traj.shape[:2])
        clearance = signed.min(axis=1)
        return {"true_min_clearance": float(clearance.min()),
                "true_collision_fraction": float(np.mean(clearance < 0.0)),
                "true_clearance_per_trajectory": clearance.tolist()}

    def _arm(self, folder: Path) -> dict:
        from vger_jax.arm.command import arm_command
        from vger_jax.arm.evaluate import place_base
        from vger_jax.arm.model import load_arm

        s = self.settings
        scene = _scene(s)
        goal = self.goal()
        placed = place_base(load_arm("panda"), scene.field, goal)
        rotation = np.asarray(placed.base_rotation)
        yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
        base = np.asarray(placed.base_position, np.float64)
        metrics = arm_command(self.run.root / "udf", goal, out=folder, base_position=tuple(base.tolist()), base_yaw=yaw,
                              steps=s.arm_steps, seed=s.seed)
        atomic_write_json(folder / "placement.json", {"base_position": base.tolist(), "base_yaw": yaw,
                                                       "rule": "vger_jax.arm.evaluate.place_base on the scene's exact geometry"})
        return {"base_position": base.tolist(), "base_yaw": yaw,
                "manifest": {"base_position": base.tolist(), "base_yaw": yaw}}

    def _report(self) -> Path:
        from vger_jax.viz.report import write_report

        return write_report(self.run.root, self.manifest)

    def _check_real_backends(self) -> None:
        s = self.settings
        names = [s.video] if VIDEO_BACKENDS[s.video] == "real" else []
        names += [n for n in (s.fusion, s.single_view) if {**FUSION_BACKENDS, **SINGLE_VIEW_BACKENDS}.get(n) == "real"]
        if not names:
            return
        from vger_jax.host import adapters

        for name in names:
            maker = adapters.make_video_generator if name in VIDEO_BACKENDS else adapters.make_reconstructor
            maker(name, **backend_settings(s, name))  # checks the weight paths; imports no torch

    # ---- driver

    def run_all(self) -> dict:
        s = self.settings
        input_spec = {"image_sha256": None, "size": s.image_size, "scene": s.scene, "video": s.video}
        if self.image_path is not None:
            self.image = image = load_image(self.image_path)  # a bad file fails here, before anything is written
            input_spec["image_sha256"] = hashlib.sha256(image.rgb.tobytes() + str(image.rgb.shape).encode()).hexdigest()
        self._check_real_backends()  # missing weights fail here, before anything is written
        self.run.root.mkdir(parents=True, exist_ok=True)
        self._write_manifest()
        self._stage("input", input_spec, (), self._input)
        self._stage("video", {"backend": s.video, "n_frames": s.n_frames, "preset": s.camera_preset, "seed": s.seed,
                              "scene": s.scene, "weights": _weights(s, s.video)}, ("input",), self._video)
        self._stage("reconstruction", {"backend": s.fusion, "k": s.k_frames, "seed": s.seed, "scene": s.scene,
                                       "weights": _weights(s, s.fusion)}, ("video",), self._reconstruction)
        self._stage("cloud", {"threshold": s.confidence_threshold, "percentile": s.confidence_percentile},
                    ("reconstruction",), self._cloud)
        if s.single_view != "none":
            self._stage("single_view", {"backend": s.single_view, "seed": s.seed, "scene": s.scene,
                                        "weights": _weights(s, s.single_view)}, ("video",), self._single_view)
        else:
            self._skip("single_view", "no single-view baseline asked for")
        self._stage("udf", {"preset": s.udf_preset, "steps": s.udf_steps, "n_points": s.n_points,
                            "far_fraction": s.far_fraction, "options": dict(s.udf_options), "seed": s.seed}, ("cloud",), self._udf, resumable=True)
        self._stage("rollout", {"goal": s.goal, "n_starts": s.n_starts, "steps": s.rollout_steps, "dt": s.dt,
                                "integrator": s.integrator, "seed": s.seed, "scene": s.scene,
                                "uncertainty_radius": s.uncertainty_radius}, ("udf",), self._rollout)
        if s.arm:
            self._stage("arm", {"goal": s.goal, "steps": s.arm_steps, "seed": s.seed, "scene": s.scene}, ("udf",),
                        self._arm)
        else:
            self._skip("arm", "not asked for (--arm)")
        # The report is cheap and reflects the whole run: written anew every time.
        t0 = time.perf_counter()
        self.log(f"[{len(STAGES)}/{len(STAGES)}] report: writing")
        self._report()
        self.outcomes["report"] = StageOutcome("report", _key({k: o.key for k, o in self.outcomes.items()}), "ran",
                                               time.perf_counter() - t0, {})
        self._write_manifest()
        return self.manifest


def run_pipeline(image: str | os.PathLike | None, out: str | os.PathLike, settings: RunSettings | None = None, *,
                 progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Runs (or resumes) the whole pipeline into ``out``; returns the manifest (see the module docstring)."""
    settings = settings or RunSettings()
    if settings.arm:  # MJX's CPU flag, before the UDF fit initialises jax (vger_jax._env)
        from vger_jax._env import configure_xla_flags

        configure_xla_flags(arm=True)
    return Pipeline(out, settings, image=image, progress=progress, log=log).run_all()


def summarize_run(manifest: dict, out: str | os.PathLike) -> str:
    """A few lines for the terminal: where everything is, and the headline numbers."""
    out = Path(out)
    stages = manifest["stages"]
    lines = [f"run: {out}" + ("  (SYNTHETIC backends)" if manifest["synthetic"] else "")]
    for name in STAGES:
        if name in stages:
            st = stages[name]
            where = "" if st["status"] == "skipped" else f"  {out / name}" if name != "report" else f"  {out / 'report.md'}"
            lines.append(f"  {name:<15} {st['status']:<9} {st['seconds']:7.1f} s{where}")
    roll = stages.get("rollout", {})
    if "reached_fraction" in roll:
        lines.append(f"  rollouts: reached {100 * roll['reached_fraction']:.0f}%, collided (UDF) "
                     f"{100 * roll['collision_fraction']:.0f}%")
    if manifest.get("synthetic_note"):
        lines.append(f"  ({manifest['synthetic_note']})")
    lines.append(f"  manifest: {out / MANIFEST_FILE}")
    return "\n".join(lines)
