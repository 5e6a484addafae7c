"""Every setting of a pipeline run, declared once: the run's own (backends, frames, seed) and,
nested, the stage configs (``UDFConfig``, ``PolicyConfig``, ``RolloutSettings``, ``ArmSettings``).

``vger run`` and ``vger demo`` are built from these dataclasses by tyro (``vger_jax.cli``), so a
new field of a stage config is a new flag (``--udf.omega0``, ``--policy.k``, ``--arm.steps``)
without a line of CLI code. Fields with a fixed set of values are ``Literal`` types.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import TYPE_CHECKING, Annotated, Any, Literal

import tyro

from vger_jax.arm.settings import ArmSettings
from vger_jax.host.cameras import CAMERA_PRESETS
from vger_jax.policy.metric import PolicyConfig
from vger_jax.policy.settings import RolloutSettings
from vger_jax.scenes.suite import SCENE_NAMES
from vger_jax.udf.config import UDFConfig


class PipelineError(ValueError):
    """A problem with the run's input or settings (the CLI exits 2 on it)."""


# Backends by name, and whether each is an offline (synthetic) one.
VIDEO_BACKENDS = {"rendered": "synthetic", "seva": "real"}
FUSION_BACKENDS = {
    "depth-fusion": "synthetic",
    "single-view-depth": "synthetic",
    "dust3r": "real",
    "vggt": "real",
    "depth-anything": "real",
}
SINGLE_VIEW_BACKENDS = {"single-view-depth": "synthetic", "depth-anything": "real", "none": None}
VideoBackend = Literal["rendered", "seva"]
FusionBackend = Literal["depth-fusion", "single-view-depth", "dust3r", "vggt", "depth-anything"]
SingleViewBackend = Literal["single-view-depth", "depth-anything", "none"]
if TYPE_CHECKING:  # a Literal built from a tuple is a runtime type (tyro reads it), not a static one
    SceneName = CameraPreset = str
else:
    SceneName = Literal[SCENE_NAMES]
    CameraPreset = Literal[CAMERA_PRESETS]
UDFPreset = Literal["quick", "quick_siren", "paper", "paper_grid"]
UDF_PRESETS = ("quick", "quick_siren", "paper", "paper_grid")
RUN_PRESETS = (*UDF_PRESETS, "smoke")
# Images smaller than this (shorter side, pixels) are too small for any of the models.
MIN_IMAGE_SIDE = 32


def _weights_from_cli(items: list[str]) -> tuple[tuple[str, str], ...]:
    pairs = []
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--weights takes NAME=PATH, got {item!r}")
        pairs.append((name, path))
    return tuple(pairs)


# On the command line: NAME=PATH entries; in Python: (name, path) pairs or a dict.
_WeightsCLI = tyro.constructors.PrimitiveConstructorSpec(
    nargs="*",
    metavar="NAME=PATH [NAME=PATH ...]",
    instance_from_str=_weights_from_cli,
    is_instance=lambda value: isinstance(value, tuple),
    str_from_instance=lambda pairs: [f"{k}={v}" for k, v in pairs],
)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Every setting of a pipeline run; defaults are the paper's where it has one.

    The run's ``seed`` seeds every stage: it is copied into ``udf.seed`` (a different
    ``udf.seed`` is refused rather than silently overruled). The presets are the classmethods
    ``quick`` (a CPU-sized UDF fit), ``paper`` (the paper's 16 000-step fit) and ``smoke``
    (seconds; its numbers mean nothing).
    """

    video: VideoBackend = "rendered"  # video backend: seva (Stable Virtual Camera) or rendered (synthetic)
    fusion: FusionBackend = "depth-fusion"  # reconstructor: dust3r, vggt, depth-anything, or an offline one (synthetic)
    single_view: SingleViewBackend | None = (
        None  # single-view baseline cloud (default: single-view-depth when synthetic, else none)
    )
    scene: SceneName | None = (
        None  # synthetic scene the offline backends render (their geometry, and the report's truth)
    )
    image_size: int = 256  # frame side of the offline renderer, pixels (the real models resize to their own sizes)
    n_frames: int = 21  # frames of the generated video (Seva: 21 per pass)
    camera_preset: CameraPreset | None = None  # camera path (default: the scene's, or orbit for a real image)
    k_frames: int = 10  # frames given to the reconstructor, spread uniformly, frame 0 kept (paper: 10)
    confidence_threshold: float | None = (
        None  # cloud stage: keep points with at least this confidence (the model's units)
    )
    confidence_percentile: float | None = None  # cloud stage: keep points above this percentile of confidence
    goal: tuple[float, float, float] | None = (
        None  # policy goal X Y Z in the cloud's units (default: the scene's first task, else the freest point)
    )
    seed: int = 0  # seed of every random choice of every stage
    udf: UDFConfig = dataclasses.field(default_factory=UDFConfig.quick)  # the UDF fit (the preset's recipe)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)  # the metric policy of the rollouts
    rollout: RolloutSettings = dataclasses.field(default_factory=RolloutSettings)  # the policy rollouts
    run_arm: Annotated[bool, tyro.conf.arg(aliases=("--arm",))] = (
        False  # also drive the arm (synthetic scenes only: needs metres)
    )
    arm: ArmSettings = dataclasses.field(default_factory=ArmSettings)  # the arm stage
    weights: Annotated[
        tuple[tuple[str, str], ...], _WeightsCLI
    ] = ()  # local model files NAME=PATH (and NAME.OPTION=PATH); unset: the backend's environment variable
    torch_device: str = "cuda"  # PyTorch device of the real backends

    def __post_init__(self):
        errors = self._check()
        if errors:
            raise PipelineError("invalid run settings: " + "; ".join(errors) if len(errors) > 1 else errors[0])

    def _check(self) -> list[str]:
        """Every problem of the settings (and fills the derived defaults); empty when valid."""
        errors: list[str] = []
        if isinstance(self.arm, bool):  # the earlier form: arm=True switched the arm stage on
            import warnings

            warnings.warn(
                "RunSettings(arm=True/False) is now run_arm=...; arm holds the ArmSettings",
                DeprecationWarning,
                stacklevel=4,
            )
            object.__setattr__(self, "run_arm", self.run_arm or self.arm)
            object.__setattr__(self, "arm", ArmSettings())
        if self.video not in VIDEO_BACKENDS:
            errors.append(f"unknown video backend {self.video!r}; choose one of {sorted(VIDEO_BACKENDS)}")
        if self.fusion not in FUSION_BACKENDS:
            errors.append(f"unknown fusion backend {self.fusion!r}; choose one of {sorted(FUSION_BACKENDS)}")
        if self.single_view is None:
            object.__setattr__(self, "single_view", "single-view-depth" if self.synthetic else "none")
        if self.single_view not in SINGLE_VIEW_BACKENDS:
            errors.append(
                f"unknown single-view backend {self.single_view!r}; choose one of {sorted(SINGLE_VIEW_BACKENDS)}"
            )
        backends = {**VIDEO_BACKENDS, **FUSION_BACKENDS, **SINGLE_VIEW_BACKENDS}
        synthetic = [b for b in (self.video, self.fusion, self.single_view) if backends.get(b) == "synthetic"]  # pyright: ignore[reportArgumentType]  (__post_init__ replaces a None single_view by a name)
        if self.scene is None and synthetic:
            errors.append(
                f"the synthetic backend(s) {synthetic} render a known scene: pass --scene "
                "(one of the synthetic scenes, e.g. table)"
            )
        if self.scene is not None and self.scene not in SCENE_NAMES:
            errors.append(f"unknown scene {self.scene!r}; choose one of {list(SCENE_NAMES)}")
        if self.camera_preset is not None and self.camera_preset not in CAMERA_PRESETS:
            errors.append(f"unknown camera preset {self.camera_preset!r}; choose one of {list(CAMERA_PRESETS)}")
        for name, low in (("image_size", MIN_IMAGE_SIDE), ("n_frames", 1), ("k_frames", 1)):
            if int(getattr(self, name)) < low:
                errors.append(f"{name} must be >= {low}, got {getattr(self, name)}")
        if self.k_frames > self.n_frames:
            errors.append(f"k_frames = {self.k_frames} exceeds n_frames = {self.n_frames}")
        if self.udf.n_points < 16:
            errors.append(f"udf.n_points must be >= 16, got {self.udf.n_points}")
        if self.goal is not None and (len(self.goal) != 3 or not all(math.isfinite(float(v)) for v in self.goal)):
            errors.append(f"goal must be 3 finite numbers, got {self.goal}")
        if self.run_arm and self.scene is None:
            errors.append(
                "the arm needs geometry in metres; real reconstructions have arbitrary scale. "
                "Use --arm with a synthetic --scene only"
            )
        if self.confidence_threshold is not None and self.confidence_percentile is not None:
            errors.append("give confidence_threshold or confidence_percentile, not both")
        if self.udf.seed != self.seed:
            if self.udf.seed != UDFConfig().seed:
                errors.append(
                    f"udf.seed = {self.udf.seed} differs from seed = {self.seed}: the run's seed seeds every "
                    "stage; give --seed"
                )
            else:
                object.__setattr__(self, "udf", self.udf.replace(seed=self.seed))
        weights = self.weights.items() if isinstance(self.weights, dict) else self.weights
        pairs = []
        for entry in weights:
            if isinstance(entry, str):
                name, sep, path = entry.partition("=")
                entry = (name, path) if sep else (entry,)
            if len(entry) != 2 or not entry[0] or not entry[1]:
                errors.append(f"--weights takes NAME=PATH, got {entry!r}")
                continue
            pairs.append((str(entry[0]), str(entry[1])))
        object.__setattr__(self, "weights", tuple(sorted(dict(pairs).items())))
        return errors

    @property
    def synthetic(self) -> bool:
        """True when any stage of the run uses an offline (synthetic) backend."""
        return VIDEO_BACKENDS.get(self.video) == "synthetic" or FUSION_BACKENDS.get(self.fusion) == "synthetic"

    @property
    def udf_preset(self) -> str:
        """The UDF preset ``udf`` equals (the seed aside): one of ``UDF_PRESETS``, or custom."""
        for name in UDF_PRESETS:
            if UDFConfig.preset(name, seed=self.udf.seed) == self.udf:
                return name
        return "custom"

    def replace(self, **changes) -> RunSettings:
        return dataclasses.replace(self, **changes)

    # --- the manifest form ---

    def to_dict(self) -> dict:
        """Nested plain values (JSON-ready); ``from_dict`` inverts it."""
        d = dataclasses.asdict(self)
        d["weights"] = dict(self.weights)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RunSettings:
        """The settings of a ``to_dict`` (a manifest's ``settings``); refuses unknown keys at every level."""
        return _from_dict(cls, d, "settings")

    # --- presets ---

    @classmethod
    def quick(cls, **overrides) -> RunSettings:
        """The CPU preset: the UDF's quick recipe (``UDFConfig.quick``), everything else the paper's."""
        return cls(**{"udf": UDFConfig.quick(), **overrides})

    @classmethod
    def paper(cls, **overrides) -> RunSettings:
        """The paper's settings throughout (the 16 000-step UDF recipe, ``UDFConfig.paper``)."""
        return cls(**{"udf": UDFConfig.paper(), **overrides})

    @classmethod
    def quick_siren(cls, **overrides) -> RunSettings:
        """The CPU preset with the SIREN alone (``UDFConfig.quick_siren``, the former quick recipe)."""
        return cls(**{"udf": UDFConfig.quick_siren(), **overrides})

    @classmethod
    def paper_grid(cls, **overrides) -> RunSettings:
        """The paper's recipe with the distance grid blended in (``UDFConfig.paper_grid``):
        phantom-free, the GPU default of ``vger run``/``vger demo``."""
        return cls(**{"udf": UDFConfig.paper_grid(), **overrides})

    @classmethod
    def smoke(cls, udf_preset: UDFPreset = "quick", **overrides) -> RunSettings:
        """A seconds-scale run for tests and a first check: tiny frames, few steps; numbers mean nothing."""
        return cls(**{**_smoke_fields(udf_preset), **overrides})

    @classmethod
    def preset(cls, name: str, **overrides) -> RunSettings:
        if name not in RUN_PRESETS:
            raise PipelineError(f"unknown run preset {name!r}; choose one of {list(RUN_PRESETS)}")
        return getattr(cls, name)(**overrides)

    @classmethod
    def template(cls, **fields) -> RunSettings:
        """Defaults for the CLI parser, not validated (e.g. no scene chosen yet): tyro reads the
        fields of this instance as the flags' defaults and builds the real settings through
        ``RunSettings(...)``, which validates them."""
        values = {
            f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            for f in dataclasses.fields(cls)
        }
        unknown = set(fields) - set(values)
        if unknown:
            raise PipelineError(f"unknown RunSettings fields: {sorted(unknown)}")
        values.update(fields)
        instance = object.__new__(cls)
        for name, value in values.items():
            object.__setattr__(instance, name, value)
        return instance


def _smoke_fields(udf_preset: str = "quick") -> dict[str, Any]:
    return dict(
        image_size=64,
        n_frames=6,
        k_frames=3,
        udf=UDFConfig.preset(
            udf_preset, n_points=2000, steps=150, steps_per_chunk=50, checkpoint_every=1, surface_batch=1000
        ),
        rollout=RolloutSettings(n_starts=3, steps=150),
        arm=ArmSettings(steps=60),
    )


def preset_fields(name: str, udf_preset: str | None = None) -> dict[str, Any]:
    """The fields a run preset sets (for ``RunSettings.template``); ``udf_preset`` picks the
    UDF recipe of the smoke preset."""
    if name == "smoke":
        return _smoke_fields(udf_preset or "quick")
    if name in UDF_PRESETS:
        return {"udf": UDFConfig.preset(name)}
    raise PipelineError(f"unknown run preset {name!r}; choose one of {list(RUN_PRESETS)}")


def _from_dict(cls: type, d: Any, where: str) -> Any:
    """``cls`` (a dataclass) from nested plain values; lists become tuples; unknown keys refused."""
    if not isinstance(d, dict):
        raise PipelineError(f"{where}: expected a mapping for {cls.__name__}, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise PipelineError(f"{where}: unknown {cls.__name__} field(s) {unknown}; valid: {sorted(fields)}")
    hints = typing.get_type_hints(cls, include_extras=False)
    values = {}
    for name, value in d.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            values[name] = _from_dict(kind, value, f"{where}.{name}")
        else:
            values[name] = _tuples(value) if name != "weights" else tuple(sorted(dict(value).items()))
    try:
        return cls(**values)
    except PipelineError:
        raise
    except (TypeError, ValueError) as err:
        raise PipelineError(f"{where}: {err}") from err


def _tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def leaf_fields(cls: type = RunSettings, prefix: str = "") -> list[str]:
    """Dotted names of every non-dataclass field of ``cls``, nested ones included
    (``udf.steps``, ``arm.policy.gain``): each is one flag of ``vger run``."""
    hints = typing.get_type_hints(cls, include_extras=False)
    out = []
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            out += leaf_fields(kind, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out
