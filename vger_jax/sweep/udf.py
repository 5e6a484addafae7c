"""UDF fit sweeps: every configuration of a group trained in one ``jit(vmap(train))``.

A configuration is a full ``UDFConfig`` (a base preset plus the grid's values and a seed).
Its array-valued settings — seed (initialisation, batches, noise), σ_min, σ_max, box_margin,
ω0, α_surf, α_eik and the learning rates — are traced, so any number of them share one
compiled program; the settings that change shapes (network size, batch sizes, |P|, steps …)
are static and split the runs into groups. ω0 reaches the SIREN as an array (the module's
``omega0`` attribute is a tracer inside ``train``), both in the sine layers and in the
initialisation bounds that depend on it.

``train(inputs) -> metrics`` is the whole fit of one configuration — reference SIREN
initialisation, ``total_steps`` Adam steps in one ``lax.scan`` with the same batches
(``udf.sampling.sample_step``) and exact brute-force targets (``udf.targets``) as ``fit_udf``
with ``nn_backend="brute"`` — followed by its held-out accuracy; ``jax.vmap(train)`` over a
leading configuration axis is the sweep (``udf_sweep_function``).

Field error is measured as ``udf.accuracy.udf_accuracy`` does (same held-out draws for the
same seed): |f − d| on queries drawn like the training queries and uniformly in [-1, 1]³, in
normalised units, against float64 KD-tree distances to the configuration's own point set. The
held-out noise range is the *base* configuration's σ range for every configuration, so a σ_max
sweep is scored on one distribution.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled; pyright cannot see it)

from vger_jax import progress
from vger_jax.cloud import PointCloud
from vger_jax.numerics import safe_norm
from vger_jax.sweep.engine import FAILED, OK, Group, GroupResult, RunResult, timed_call
from vger_jax.sweep.grid import Run, SweepSpace, field_types
from vger_jax.udf.config import UDFConfig
from vger_jax.udf.sampling import sample_step, stream_keys
from vger_jax.udf.siren import Siren
from vger_jax.udf.targets import nearest_distance_brute
from vger_jax.udf.train import TrainState, make_train_step

# Traced through one compile.
UDF_ARRAY_SETTINGS = ("sigma_min", "sigma_max", "box_margin", "omega0", "alpha_surf", "alpha_eik", "learning_rate")
# Change shapes or the program: one compile per distinct combination.
UDF_STATIC_SETTINGS = (
    "n_points",
    "subsample",
    "confidence_threshold",
    "confidence_percentile",
    "surface_batch",
    "queries_per_point",
    "far_fraction",
    "hidden_layers",
    "width",
    "output",
    "matmul_precision",
    "epochs_per_lr",
    "steps",
)
UDF_NOT_SWEEPABLE = {
    "seed": "give the number of seeds with --seeds N (seeds are base_seed .. base_seed + N - 1)",
    "learning_rates": "sweep learning_rate instead (the first rate; the later ones keep their ratios to it)",
    "nn_backend": "a sweep computes its exact targets by brute force inside the jitted fit",
    "steps_per_chunk": "a sweep runs each fit as one scan (it has no chunks)",
    "checkpoint_every": "a sweep stores finished groups, not checkpoints",
    "step": "a sweep trains with the autodiff step (its omega0 and loss weights are traced per fit; "
    "the explicit pass of siren_grad.py reads them from one config)",
    # The trusted field's far-field grid and full-cloud targets are built around one fit
    # (vger_jax.udf.grid); a sweep trains and compares the SIREN alone.
    **{
        name: "a sweep trains the SIREN alone (the distance grid and full-cloud targets belong to vger fit)"
        for name in (
            "far_field",
            "grid_resolution",
            "grid_half_width",
            "blend_inner",
            "blend_outer",
            "grid_guard",
            "grid_guard_lower",
            "targets",
        )
    },
    **{
        name: "a sweep takes the cloud's points as given (sparse-point and flying-pixel filtering belong to vger fit)"
        for name in (
            "outlier_factor",
            "outlier_min_neighbors",
            "outlier_when",
            "flying_factor",
            "flying_min_support",
            "flying_ramps",
            "flying_stretched",
            "smooth_factor",
            "smooth_fit",
            "carve_margin",
        )
    },
}
UDF_SPACE = SweepSpace(
    kind="udf",
    array_names=UDF_ARRAY_SETTINGS,
    static_names=UDF_STATIC_SETTINGS,
    types={**field_types(UDFConfig), "learning_rate": float},
    not_sweepable=UDF_NOT_SWEEPABLE,
)

UDF_METRICS = (
    "field_mae",
    "field_mae_box",
    "eikonal_abs",
    "final_loss",
    "final_fit",
    "final_surf",
    "final_eik",
    "first_nonfinite_step",
)
PRIMARY_METRIC = ("field_mae", "min")  # what "best" means in a UDF sweep

TRACE_COUNT = [0]  # incremented when ``train`` is traced: lets tests count compiles


@dataclasses.dataclass(frozen=True)
class HeldOut:
    """The held-out evaluation: ``n_queries`` of each kind, drawn with ``seed`` (the default
    of ``udf_accuracy``), noise σ log-uniform in [sigma_min, sigma_max] (normalised units)."""

    n_queries: int = 20_000
    seed: int = 12345
    sigma_min: float = 0.0025
    sigma_max: float = 0.1
    batch: int = 4096  # held-out queries evaluated per vectorised block (bounds memory)

    @classmethod
    def for_config(cls, config: UDFConfig, **overrides) -> HeldOut:
        return cls(**{"sigma_min": config.sigma_min, "sigma_max": config.sigma_max, **overrides})


class UDFHyper(NamedTuple):
    """The array-valued settings of one configuration (a leading axis C when batched)."""

    seed: Any  # () int32
    sigma_min: Any  # () normalised units
    sigma_max: Any
    box_margin: Any
    omega0: Any
    alpha_surf: Any
    alpha_eik: Any
    learning_rates: Any  # (L,) one per schedule stage

    @classmethod
    def of(cls, config: UDFConfig) -> UDFHyper:
        f = lambda v: np.asarray(v, np.float32)
        return cls(
            np.asarray(config.seed, np.int32),
            f(config.sigma_min),
            f(config.sigma_max),
            f(config.box_margin),
            f(config.omega0),
            f(config.alpha_surf),
            f(config.alpha_eik),
            f(config.learning_rates),
        )


class UDFSweepInputs(NamedTuple):
    """Everything one configuration's fit reads (a leading axis C when batched).

    points (N, 3): its training points, normalised; near_queries, box_queries (Q, 3) and
    near_distances, box_distances (Q,): held-out queries and their exact distances.
    """

    hyper: UDFHyper
    points: Any
    near_queries: Any
    near_distances: Any
    box_queries: Any
    box_distances: Any


# ---------------------------------------------------------------------------- configurations


def udf_config_for(base: UDFConfig, run: Run) -> UDFConfig:
    """The full configuration of ``run``: ``base`` with the grid's values and the run's seed.
    ``learning_rate`` scales the whole schedule so its first rate is that value. Raises
    ValueError (UDFConfig's own checks) for an invalid combination."""
    values = dict(run.values)
    changes: dict[str, Any] = {"seed": run.seed, "nn_backend": "brute"}
    if "learning_rate" in values:
        lr = float(values.pop("learning_rate"))
        first = base.learning_rates[0]
        changes["learning_rates"] = tuple(lr * (r / first) for r in base.learning_rates)
    changes.update(values)
    return base.replace(**changes)


# ---------------------------------------------------------------------------- held-out data


def heldout_queries(points_n: np.ndarray, held_out: HeldOut) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(near queries (Q, 3), their distances (Q,), box queries (Q, 3), distances (Q,)), float32.

    The draws are ``udf_accuracy``'s for the same points and seed: centres from the points,
    log-uniform σ, Gaussian offsets; then uniform in [-1, 1]³. Distances: cKDTree, float64.
    """
    pts = np.asarray(points_n, np.float64)
    rng = np.random.default_rng(held_out.seed)
    n = held_out.n_queries
    centres = pts[rng.integers(0, len(pts), n)]
    sigma = np.exp(rng.uniform(np.log(held_out.sigma_min), np.log(held_out.sigma_max), (n, 1)))
    q_near = centres + sigma * rng.standard_normal((n, 3))
    q_box = rng.uniform(-1.0, 1.0, (n, 3))
    tree = cKDTree(pts)
    d_near, _ = tree.query(q_near, k=1, workers=-1)
    d_box, _ = tree.query(q_box, k=1, workers=-1)
    return (q_near.astype(np.float32), d_near.astype(np.float32), q_box.astype(np.float32), d_box.astype(np.float32))


def prepare_points(cloud: PointCloud, config: UDFConfig) -> tuple[np.ndarray, Any, dict]:
    """(training points (N, 3) normalised float32, Similarity, preprocessing report) exactly
    as ``fit_udf`` prepares them for ``config``."""
    from vger_jax.udf.train import prepare_points as fit_prepare_points

    prepared = fit_prepare_points(cloud, config)
    return prepared.points, prepared.transform, prepared.report["preprocessing"]


def udf_inputs(cloud: PointCloud, configs: Sequence[UDFConfig], held_out: HeldOut) -> tuple[UDFSweepInputs, dict]:
    """Stacked inputs (leading axis C) for configurations of one group, and a report.

    Points and held-out queries depend only on the seed within a group (its preprocessing
    settings are shared), so they are computed once per seed.
    """
    per_seed: dict[int, tuple] = {}
    report: dict = {}
    for cfg in configs:
        if cfg.seed not in per_seed:
            pts, transform, prep = prepare_points(cloud, cfg)
            per_seed[cfg.seed] = (pts, *heldout_queries(pts, held_out))
            report.setdefault("n_points", len(pts))
            report.setdefault("preprocessing", prep)
            report.setdefault("similarity", transform.to_dict())
    sizes = {len(v[0]) for v in per_seed.values()}
    if len(sizes) != 1:  # cannot happen with shared preprocessing settings; guard the stacking
        raise ValueError(f"point sets of different sizes {sorted(sizes)} in one group")
    n = sizes.pop()
    warnings = []
    if n < configs[0].n_points:
        warnings.append(
            f"the cloud has {n} points after preprocessing; |P| = {configs[0].n_points} was asked, using all {n}"
        )
    if n < configs[0].surface_batch:
        warnings.append(
            f"{n} points, fewer than |B_s| = {configs[0].surface_batch}: surface batches drawn with replacement"
        )
    report["warnings"] = warnings
    stack = lambda i: np.stack([per_seed[c.seed][i] for c in configs])
    hyper = UDFHyper(*(np.stack(v) for v in zip(*(UDFHyper.of(c) for c in configs))))
    return UDFSweepInputs(hyper, stack(0), stack(1), stack(2), stack(3), stack(4)), report


# ---------------------------------------------------------------------------- the pure fit


def piecewise_constant(learning_rates: jax.Array, boundaries: Sequence[int]):
    """The schedule count -> learning_rates[i] for boundaries[i-1] <= count < boundaries[i];
    equal to ``udf.train.make_lr_schedule`` but with the rates as a (traced) array."""
    bounds = jnp.asarray(boundaries, jnp.int32).reshape(-1)
    return lambda count: learning_rates[jnp.sum(count >= bounds)]


def make_udf_train(
    template: UDFConfig,
    *,
    eval_batch: int = 4096,
    progress_fn: progress.ProgressFn | None = None,
    every: int | None = None,
):
    """``train(inputs: UDFSweepInputs) -> metrics`` for one configuration whose static settings
    are ``template``'s (its array-valued settings are ignored: they come from ``inputs``).

    metrics: field_mae, field_mae_box (mean |f − d| on the held-out near and box queries,
    normalised units), eikonal_abs (mean |‖∇f‖ − 1| on the near queries), final_loss,
    final_fit, final_surf, final_eik (the last step's losses), first_nonfinite_step (−1 if
    none) and finite (bool: losses and errors all finite). Pure: ``jax.vmap`` it.
    eval_batch: held-out queries evaluated per vectorised block (bounds memory).
    progress_fn: ``progress_fn(step, total_steps)`` from inside the training scan after every
    ``every`` steps (``vger_jax.progress.scan``): under ``jax.vmap(train)`` one call per step
    for all configurations together, not one per configuration. None: nothing is traced.
    """
    total = template.total_steps
    boundaries = template.lr_boundaries
    sampling: dict[str, Any] = dict(
        surface_batch=template.surface_batch,
        steps_per_epoch=template.steps_per_epoch,
        queries_per_point=template.queries_per_point,
        far_fraction=template.far_fraction,
    )

    def train(inputs: UDFSweepInputs) -> dict:
        TRACE_COUNT[0] += 1  # trace-time side effect
        h = inputs.hyper
        key_init, key_surface, key_noise = stream_keys(h.seed)
        module = Siren(
            hidden_layers=template.hidden_layers,
            width=template.width,
            omega0=h.omega0,
            output=template.output,
            precision=template.matmul_precision,
        )
        params = module.init(key_init, jnp.zeros((1, 3), jnp.float32))["params"]
        optimizer = optax.adam(piecewise_constant(h.learning_rates, boundaries))
        state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params))
        step = make_train_step(module, optimizer, h)
        points = inputs.points

        def body(state, t):
            batch = sample_step(
                points,
                t,
                key_surface,
                key_noise,
                sigma_min=h.sigma_min,
                sigma_max=h.sigma_max,
                box_margin=h.box_margin,
                **sampling,
            )
            targets = nearest_distance_brute(batch.queries, points)
            return step(state, (batch.surface, batch.queries, targets))

        state, losses = progress.scan(
            body, state, jnp.arange(total, dtype=jnp.int32), progress_fn=progress_fn, every=every
        )
        f = lambda x: module.apply({"params": state.params}, x)
        f_near, g_near = jax.lax.map(
            jax.value_and_grad(f), inputs.near_queries, batch_size=min(eval_batch, inputs.near_queries.shape[0])
        )
        f_box = jax.lax.map(f, inputs.box_queries, batch_size=min(eval_batch, inputs.near_queries.shape[0]))
        row_ok = jnp.all(jnp.isfinite(losses), axis=1)
        metrics = {
            "field_mae": jnp.mean(jnp.abs(f_near - inputs.near_distances)),
            "field_mae_box": jnp.mean(jnp.abs(f_box - inputs.box_distances)),
            "eikonal_abs": jnp.mean(jnp.abs(safe_norm(g_near) - 1.0)),
            "final_loss": losses[-1, 0],
            "final_fit": losses[-1, 1],
            "final_surf": losses[-1, 2],
            "final_eik": losses[-1, 3],
            "first_nonfinite_step": jnp.where(jnp.all(row_ok), -1, jnp.argmin(row_ok)).astype(jnp.int32),
        }
        metrics["finite"] = (
            jnp.all(row_ok) & jnp.isfinite(metrics["field_mae"]) & jnp.isfinite(metrics["field_mae_box"])
        )
        return metrics

    return train


def udf_sweep_function(
    template: UDFConfig,
    *,
    eval_batch: int = 4096,
    progress_fn: progress.ProgressFn | None = None,
    every: int | None = None,
):
    """The sweep core: ``f(inputs) -> metrics`` over a leading configuration axis (C, ...),
    i.e. ``jax.jit(jax.vmap(train))``. Row i of the output depends only on row i of the
    inputs, so the axis can be sharded over devices (``vger_jax.parallel.batch_map``).
    progress_fn, every: the training steps' progress (``make_udf_train``)."""
    return jax.jit(jax.vmap(make_udf_train(template, eval_batch=eval_batch, progress_fn=progress_fn, every=every)))


# ---------------------------------------------------------------------------- one group


def interpret_udf_metrics(raw: dict, i: int) -> RunResult:
    """The host-side record of row i of ``train``'s batched output."""
    metrics = {m: _num(raw[m][i]) for m in UDF_METRICS}
    metrics["first_nonfinite_step"] = int(raw["first_nonfinite_step"][i])
    if bool(raw["finite"][i]):
        metrics["first_nonfinite_step"] = None
        return RunResult(OK, "", metrics)
    step = metrics["first_nonfinite_step"]
    # A diverged fit's other numbers (e.g. a zero gradient norm from NaN) mean nothing.
    metrics = {m: None for m in UDF_METRICS} | {"first_nonfinite_step": step if step >= 0 else None}
    if step >= 0:
        reason = f"non-finite loss from step {step} (diverged)"
    else:
        reason = "non-finite held-out field error"
    return RunResult(FAILED, reason, metrics)


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def run_udf_group(
    group: Group, cloud: PointCloud, held_out: HeldOut, *, sweep_fn=None, progress_fn: progress.ProgressFn | None = None
) -> GroupResult:
    """Fits every valid configuration of ``group`` in one ``jit(vmap(train))`` call.

    sweep_fn: a replacement for ``udf_sweep_function`` (same arguments; returns the batched
    function), e.g. one that shards the configuration axis over a mesh; it is passed
    ``progress_fn`` only when one is given. progress_fn: ``progress_fn(step, total_steps)``
    from inside the group's training loop, so a bar moves within the group.
    """
    valid = group.valid
    configs = [group.configs[i] for i in valid]
    inputs, report = udf_inputs(cloud, configs, held_out)
    extra: dict[str, Any] = {} if progress_fn is None else {"progress_fn": progress_fn}
    fn = (sweep_fn or udf_sweep_function)(configs[0], eval_batch=held_out.batch, **extra)
    raw, compile_s, run_s = timed_call(fn, inputs)
    results: list[RunResult | None] = [None] * len(group.runs)
    for j, i in enumerate(valid):
        results[i] = interpret_udf_metrics(raw, j)
    empty = {m: None for m in UDF_METRICS}
    for i, err in enumerate(group.errors):
        if err is not None:
            results[i] = RunResult(FAILED, err, dict(empty))
    report["steps"] = configs[0].total_steps
    report["configurations_vmapped"] = len(configs)
    return GroupResult(
        group.index,
        group.key,
        [r.index for r in group.runs],
        results,  # pyright: ignore[reportArgumentType]  (every slot is filled above)
        compile_s=compile_s,
        run_s=run_s,
        info=report,
    )
