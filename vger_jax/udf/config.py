"""Configuration of a UDF fit. Defaults are the paper's (Table A1)."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

NNBackend = Literal["auto", "kdtree", "brute"]
TrainStepKind = Literal["autodiff", "explicit"]
TRAIN_STEPS = ("autodiff", "explicit")


@dataclasses.dataclass(frozen=True)
class UDFConfig:
    """Everything that determines a fit; a fit is a deterministic function of (cloud, config).

    The paper trains 2000 *epochs* per learning rate with |P| = 10 000 and |B_s| = 5000, i.e.
    2 steps an epoch and 16 000 steps in all. ``steps`` overrides the total; the learning-rate
    boundaries then keep their fractions of the run.
    """

    # --- the point set (Sec. 3.2) ---
    n_points: int = 10_000  # |P|: points kept after filtering (uniform subsample)
    subsample: Literal["uniform", "farthest"] = "uniform"  # how |P| is drawn from the cloud
    confidence_threshold: float | None = None  # drop points with confidence below this
    confidence_percentile: float | None = None  # or below this percentile of confidence
    outlier_factor: float | None = (
        None  # drop points with < outlier_min_neighbors others within this × median NN spacing (not in the paper)
    )
    outlier_min_neighbors: int = 3
    outlier_when: Literal["always", "nonfinite", "flattened"] = (
        "always"  # "nonfinite": only when the given cloud has NaN/inf rows (an organised depth scan); "flattened": NaN rows but no PointCloud.grid (outliers.py)
    )
    flying_factor: float | None = (
        None  # organised clouds (PointCloud.grid) only: drop pixels with < flying_min_support of 8 neighbours within this × the pixel footprint (cloud/flying.py; not in the paper)
    )
    flying_min_support: int = 3  # supporting grid neighbours (1..8) a pixel needs to stay
    flying_ramps: bool = (
        False  # the flying-pixel filter also keeps grazing-angle surfaces (ramps on the grid; cloud/flying.py)
    )
    flying_stretched: Literal["off", "single_view", "always"] = (
        "off"  # the flying-pixel filter also keeps stretched runs (grazing surfaces under depth noise): on single-view grids, on every grid, or not (cloud/flying.py)
    )
    smooth_factor: float | None = (
        None  # organised clouds only: move each pixel onto the surface fitted to its 5x5 surface neighbours (within this × footprint; smooth_fit; cloud/flying.py; not in the paper)
    )
    smooth_fit: Literal["affine", "plane"] = (
        "affine"  # the smoothing's local surface: affine in the pixel offsets, or the orthogonal plane ("plane", before EXPERIMENTS 5.8; cloud/flying.py)
    )
    carve_margin: float | None = (
        None  # organised multi-view clouds only: drop points another view saw through by more than this share of its depth (cloud/carving.py; not in the paper)
    )
    # --- queries (multi-scale noise) ---
    surface_batch: int = 5_000  # |B_s|: surface points per step
    queries_per_point: int = 1  # noisy queries drawn around each surface point, |B_q| = |B_s|·this
    sigma_min: float = 0.0025  # σ_min of the log-uniform noise scale
    sigma_max: float = 0.1  # σ_max of the log-uniform noise scale
    far_fraction: float = 0.0  # share of B_q drawn uniformly in the box [-box_margin, box_margin]³ (not in the paper)
    box_margin: float = 1.1  # half-width of that box, normalised units
    # --- the network ---
    hidden_layers: int = 3  # SIREN sine layers
    width: int = 256  # SIREN width
    omega0: float = 25.0  # SIREN ω0
    output: Literal["abs", "linear"] = "abs"  # f = |readout| (non-negative; see siren.py) or the raw readout
    matmul_precision: Literal["highest", "high", "default"] = "highest"  # SIREN matmuls; GPU "default" is TF32
    # --- the far field (not in the paper; see grid.py) ---
    far_field: Literal["none", "grid"] = (
        "none"  # "grid": exact distances to the full cloud on a grid, blended with the SIREN
    )
    grid_resolution: int = 128  # G: nodes per axis of the distance grid
    grid_half_width: float = 1.1  # the grid spans [-this, this]³, normalised units
    blend_inner: float = 0.04  # grid distance below which the SIREN alone answers
    blend_outer: float = 0.08  # grid distance above which the grid alone answers
    grid_guard: bool = True  # clip the SIREN to [ℓ, g] (bounds over- and under-reads; grid.py)
    grid_guard_lower: Literal["interpolated", "corners", "by_views"] = (
        "interpolated"  # ℓ: g − h·√3/2, or the corners' cones max_c(d_c − |c − x|) (>= g − h·√3/2; grid.py); "by_views": corners on an organised grid of several views, else interpolated (resolved_for)
    )
    targets: Literal["subsample", "cloud"] = (
        "subsample"  # L_fit targets: distance to the |P| points or to the full cloud
    )
    # --- the loss ---
    alpha_surf: float = 0.5  # weight of L_surf = mean |f(p)|
    alpha_eik: float = 0.1  # weight of L_eik = mean (|∇f(q)| − 1)²
    # --- optimisation ---
    learning_rates: tuple[float, ...] = (3e-4, 1e-4, 5e-5, 1e-5)  # Adam, piecewise constant
    epochs_per_lr: int = 2000  # epochs spent at each learning rate
    steps: int | None = None  # total steps; None: epochs_per_lr · len(learning_rates) · steps_per_epoch
    seed: int = 0  # initialisation, sampling, noise
    # --- execution (does not change the maths, except rounding: 'brute' vs 'kdtree', 'autodiff' vs 'explicit') ---
    nn_backend: NNBackend = "auto"  # exact NN targets: host KD-tree (CPU) or brute force in jit (GPU)
    step: TrainStepKind = "autodiff"  # the optimiser step's loss: "autodiff" (jax.grad of the flax SIREN's vmapped value_and_grad) or "explicit" (siren_grad.py's value-and-gradient pass; same maths, float32 rounding)
    steps_per_chunk: int = 200  # steps per jitted lax.scan dispatch
    checkpoint_every: int = 10  # chunks between checkpoints (and at least every 30 s) when a folder is given

    def __post_init__(self):
        errors = []
        for name in (
            "n_points",
            "surface_batch",
            "queries_per_point",
            "hidden_layers",
            "width",
            "epochs_per_lr",
            "steps_per_chunk",
            "checkpoint_every",
            "outlier_min_neighbors",
        ):
            if getattr(self, name) < 1:
                errors.append(f"{name} must be >= 1 (got {getattr(self, name)})")
        if not 0 < self.sigma_min <= self.sigma_max:
            errors.append(f"need 0 < sigma_min <= sigma_max (got {self.sigma_min}, {self.sigma_max})")
        if not self.learning_rates or any(lr <= 0 for lr in self.learning_rates):
            errors.append(f"learning_rates must be positive and non-empty (got {self.learning_rates})")
        if not 0.0 <= self.far_fraction < 1.0:
            errors.append(f"far_fraction must be in [0, 1) (got {self.far_fraction})")
        if self.steps is not None and self.steps < 1:
            errors.append(f"steps must be >= 1 (got {self.steps})")
        if self.omega0 <= 0:
            errors.append(f"omega0 must be > 0 (got {self.omega0})")
        if self.confidence_threshold is not None and self.confidence_percentile is not None:
            errors.append("give confidence_threshold or confidence_percentile, not both")
        if self.output not in ("abs", "linear"):
            errors.append(f"output must be abs or linear (got {self.output!r})")
        if self.outlier_factor is not None and self.outlier_factor <= 0:
            errors.append(f"outlier_factor must be > 0 (got {self.outlier_factor})")
        if self.flying_factor is not None and not self.flying_factor > 0:
            errors.append(f"flying_factor must be > 0 (got {self.flying_factor})")
        if self.smooth_factor is not None and not self.smooth_factor > 0:
            errors.append(f"smooth_factor must be > 0 (got {self.smooth_factor})")
        if self.smooth_fit not in ("affine", "plane"):
            errors.append(f"smooth_fit must be 'affine' or 'plane' (got {self.smooth_fit!r})")
        if self.flying_stretched not in ("off", "single_view", "always"):
            errors.append(f"flying_stretched must be 'off', 'single_view' or 'always' (got {self.flying_stretched!r})")
        if self.carve_margin is not None and not 0 < self.carve_margin < 1:
            errors.append(f"carve_margin must be in (0, 1) (got {self.carve_margin})")
        if not 1 <= self.flying_min_support <= 8:
            errors.append(f"flying_min_support must be in 1..8 (got {self.flying_min_support})")
        if self.outlier_when not in ("always", "nonfinite", "flattened"):
            errors.append(f"outlier_when must be always, nonfinite or flattened (got {self.outlier_when!r})")
        if self.far_field not in ("none", "grid"):
            errors.append(f"far_field must be none or grid (got {self.far_field!r})")
        if self.grid_guard_lower not in ("interpolated", "corners", "by_views"):
            errors.append(f"grid_guard_lower must be interpolated, corners or by_views (got {self.grid_guard_lower!r})")
        if self.grid_resolution < 2:
            errors.append(f"grid_resolution must be >= 2 (got {self.grid_resolution})")
        if self.grid_half_width <= 0:
            errors.append(f"grid_half_width must be > 0 (got {self.grid_half_width})")
        if not 0 <= self.blend_inner < self.blend_outer:
            errors.append(f"need 0 <= blend_inner < blend_outer (got {self.blend_inner}, {self.blend_outer})")
        if self.targets not in ("subsample", "cloud"):
            errors.append(f"targets must be subsample or cloud (got {self.targets!r})")
        if self.nn_backend not in ("auto", "kdtree", "brute"):
            errors.append(f"nn_backend must be auto, kdtree or brute (got {self.nn_backend!r})")
        if self.step not in TRAIN_STEPS:
            errors.append(f"step must be one of {', '.join(TRAIN_STEPS)} (got {self.step!r})")
        if errors:
            raise ValueError("invalid UDFConfig: " + "; ".join(errors))
        object.__setattr__(self, "learning_rates", tuple(float(v) for v in self.learning_rates))

    # --- derived quantities ---
    @property
    def steps_per_epoch(self) -> int:
        """Steps that visit |P| once (at least one)."""
        return max(1, self.n_points // self.surface_batch)

    @property
    def total_steps(self) -> int:
        if self.steps is not None:
            return self.steps
        return self.epochs_per_lr * len(self.learning_rates) * self.steps_per_epoch

    @property
    def lr_boundaries(self) -> tuple[int, ...]:
        """Step at which each learning rate after the first begins."""
        n = len(self.learning_rates)
        return tuple(int(round(self.total_steps * i / n)) for i in range(1, n))

    @property
    def query_batch(self) -> int:
        return self.surface_batch * self.queries_per_point

    def replace(self, **changes) -> UDFConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> UDFConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown UDFConfig fields: {sorted(unknown)}")
        d = dict(d)
        if "learning_rates" in d:
            d["learning_rates"] = tuple(d["learning_rates"])
        return cls(**d)

    # --- presets ---
    @classmethod
    def paper(cls, **overrides) -> UDFConfig:
        """The paper's recipe exactly: |P| = 10 000, |B_s| = 5000, 16 000 steps, SIREN 3×256,
        ω0 = 25, queries only near the surface (pass ``far_fraction=0.25`` to also teach free space)."""
        return cls(**overrides)

    def resolved_for(self, cloud) -> UDFConfig:
        """This config with what depends on the cloud settled: ``grid_guard_lower = "by_views"``
        becomes "corners" on an organised cloud of several views (``PointCloud.grid`` and
        ``n_images`` > 1) and "interpolated" on any other, or without one (None; ``fit_udf``
        and ``init_udf`` call it first, so a UDF's config is concrete). Measured on the sensor-like scans (EXPERIMENTS.md
        5.8): on ten views the corners' bound takes the office's false obstacles from 0.115 to
        0.069 % and leaves every missed rate <= 0.086 %; on one view it raises the missed rates,
        because there the SIREN's smooth under-read fills the holes the cleaning leaves."""
        if self.grid_guard_lower != "by_views":
            return self
        views = cloud.n_images if cloud is not None and cloud.grid is not None else 1
        return dataclasses.replace(self, grid_guard_lower="corners" if views > 1 else "interpolated")

    @classmethod
    def quick(cls, **overrides) -> UDFConfig:
        """The CPU default (``vger fit``): the paper's network and loss, fewer points and steps
        (|P| = 4000, |B_s| = 2000, 1200 steps), and three deviations from the paper for a field a
        policy can trust (issue 14; measured in EXPERIMENTS.md, "Field trust"):

        * ``far_field = "grid"``: exact distances to the FULL cloud on a 128³ grid, blended with
          the SIREN beyond 0.04–0.08 (normalised) from the points and clipping it to
          [ℓ, g] everywhere, ℓ = g − 0.015 or, on a scan of several views, the grid corners'
          tighter bound (``grid.py``; ``grid_guard_lower = "by_views"``). Cabinet fused cloud
          (304 000 points), 10⁵ box queries: false obstacles 7.5 % -> 0.00 %, phantoms 1283 -> 0
          (EXPERIMENTS.md).
        * ``targets = "cloud"``: L_fit's distances are to the full cloud, not to the |P| kept
          points, so the network does not learn holes between them (missed obstacles).
        * Scan cleaning of organised depth scans. With the pixel grid (``PointCloud.grid``, as an
          organised PCD or an (H, W, 3) / (V, H, W, 3) NPZ loads): the flying-pixel filter
          (``flying_factor`` = 3, ``flying_min_support`` = 3, ``flying_ramps``: surfaces seen at
          a grazing angle kept; ``flying_stretched = "single_view"``: on a single view, also
          grazing surfaces under depth noise) and smoothing (``smooth_factor`` = 3, the
          affine fit on the pixel offsets, ``smooth_fit``) on the grid
          (``vger_jax.cloud.flying``), before the NaN rows go; on a grid of several views,
          free-space carving (``carve_margin`` = 0.05: points another view saw through,
          ``vger_jax.cloud.carving``). A scan that kept its NaN rows but lost its grid (e.g. saved as PLY) gets the
          sparse-point filter (``outliers.py``, ``outlier_factor`` = 4, ``outlier_when =
          "flattened"``) instead. A fused or cleaned cloud (no NaN rows, no grid) is not
          cleaned: there the filters drop real, sparse grazing-angle points. Chosen by
          measurement on the sensor-like scans of the six scenes (EXPERIMENTS.md, sections 5.1,
          5.4, 5.6, 5.7 and 5.8). ``vger fit --sensor-filter always|off`` (``outlier_when="always"``;
          ``outlier_factor``, ``flying_factor``, ``smooth_factor`` and ``carve_margin`` None)
          overrides it.

        With the grid answering far away, no queries are spent in free space (``far_fraction``
        = 0). ``quick_siren`` is the former SIREN-only preset.

        The optimiser step is the explicit value-and-gradient pass (``step = "explicit"``,
        ``siren_grad.py``): the paper's loss and the same maths as ``"autodiff"`` (one step agrees
        to float32 rounding, tests/test_udf_fit.py), 2–3 % less training time on the 2-core CPU
        (1200 steps: 108.2–108.9 s against 110.4–112.2 s, the same held-out MAE; BENCHMARKS.md,
        "UDF fit on the 2-core CPU (default preset)").
        """
        base: dict[str, Any] = dict(
            n_points=4000,
            surface_batch=2000,
            epochs_per_lr=150,
            steps_per_chunk=100,
            far_fraction=0.0,
            far_field="grid",
            targets="cloud",
            outlier_factor=4.0,
            outlier_when="flattened",
            flying_factor=3.0,
            flying_min_support=3,
            flying_ramps=True,
            flying_stretched="single_view",
            smooth_factor=3.0,
            carve_margin=0.05,
            grid_guard_lower="by_views",
            step="explicit",
        )
        base.update(overrides)
        return cls(**base)

    @classmethod
    def quick_siren(cls, **overrides) -> UDFConfig:
        """The former quick preset: SIREN only, a quarter of the queries uniform in the box.

        The far queries are not in the paper. Without them the field is unconstrained farther
        than σ_max from the points, and SIREN fills free space with spurious near-zero valleys
        that a policy mistakes for obstacles (default cloud, 1200 steps: held-out |f − d|
        uniform in the box 0.19 without, 0.015 with; near the surface 0.010 vs 0.009). They
        still leave phantoms: cabinet fused cloud, 10⁵ box queries: 7.5 % false obstacles,
        1283 phantoms, 1.6 % missed obstacles (2-core machine, see EXPERIMENTS.md).
        """
        base: dict[str, Any] = dict(
            n_points=4000, surface_batch=2000, epochs_per_lr=150, steps_per_chunk=100, far_fraction=0.25
        )
        base.update(overrides)
        return cls(**base)

    @classmethod
    def paper_grid(cls, **overrides) -> UDFConfig:
        """The paper's recipe (16 000 steps, |P| = 10 000, |B_s| = 5000) with the quick preset's
        two deviations (distance grid, full-cloud targets): the GPU choice.

        Measured on one H100 at the default cloud, seeds 0-2 (EXPERIMENTS.md §3c, BENCHMARKS.md
        "2026-12-24, night"): held-out MAE 0.0048-0.0049 on the training distribution and
        0.0016-0.0017 uniform in the box, no false or missed obstacles; the paper as written:
        0.0069, 0.174 and 61 % false obstacles. The grid changes only d >= 0.02."""
        base: dict[str, Any] = dict(far_field="grid", targets="cloud")
        base.update(overrides)
        return cls(**base)

    @classmethod
    def preset(cls, name: str, **overrides) -> UDFConfig:
        presets = {"paper": cls.paper, "quick": cls.quick, "quick_siren": cls.quick_siren, "paper_grid": cls.paper_grid}
        if name not in presets:
            raise ValueError(f"unknown UDF preset {name!r}; choose one of {sorted(presets)}")
        return presets[name](**overrides)


def lr_at(config: UDFConfig, step: int) -> float:
    """The learning rate in force at ``step`` (host-side mirror of the optax schedule)."""
    i = sum(step >= b for b in config.lr_boundaries)
    return config.learning_rates[i]
