"""Fitting a SIREN UDF to a point cloud (Sec. 3.2): L = L_fit + α_surf L_surf + α_eik L_eik.

The loop runs ``steps_per_chunk`` optimiser steps per dispatch inside one jitted
``lax.scan``. Batches are a pure function of (points, seed, step) (see ``sampling.py``), so
an interrupted fit resumed from its checkpoint ends bit-for-bit where an uninterrupted one
would. Exact nearest-neighbour targets come from a host KD-tree (computed for the next chunk
while the current one trains) or from brute force inside jit (``targets.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization, struct

from vger_jax import layout
from vger_jax.cloud import PointCloud, Similarity, prepare_cloud, subsample_cloud
from vger_jax.numerics import safe_norm
from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json
from vger_jax.udf.config import UDFConfig
from vger_jax.udf.grid import distance_grid
from vger_jax.udf.model import UDF
from vger_jax.udf.outliers import sparse_filter_applies, sparse_point_mask
from vger_jax.udf.safety import SafetyReport, SafetyThresholds, field_safety
from vger_jax.udf.sampling import Batches, sample_chunk, stream_keys
from vger_jax.udf.siren import Siren, init_siren, siren_for
from vger_jax.udf.targets import KDTreeTargets, brute_targets, pad_target_points

LOSS_NAMES = ("loss", "fit", "surf", "eik")
CHECKPOINT_FORMAT = 1
CHECKPOINT_SECONDS = 30.0  # also checkpoint after any chunk that ends this long after the last save


class RunMismatchError(ValueError):
    """A checkpoint or output folder that belongs to a different run (config or cloud)."""


class TrainState(struct.PyTreeNode):
    step: jax.Array  # () int32, steps taken
    params: Any  # flax parameters (a nested dict or FrozenDict)
    opt_state: optax.OptState


def make_lr_schedule(config: UDFConfig) -> optax.Schedule:
    """The paper's piecewise-constant learning rates (each for an equal share of the steps)."""
    return optax.join_schedules(
        [optax.constant_schedule(lr) for lr in config.learning_rates], list(config.lr_boundaries)
    )


def make_optimizer(config: UDFConfig) -> optax.GradientTransformation:
    """Adam with the piecewise-constant schedule."""
    return optax.adam(make_lr_schedule(config))


def udf_loss(params, module: Siren, config: UDFConfig, surface: jax.Array, queries: jax.Array, targets: jax.Array):
    """Returns (L, (L, L_fit, L_surf, L_eik)). surface (B_s,3), queries (B_q,3), targets (B_q,).

    Only ``config.alpha_surf`` and ``config.alpha_eik`` are read: any object with those two
    attributes will do, floats or () arrays (a sweep passes traced loss weights).
    """
    f = lambda x: module.apply({"params": params}, x)
    f_surface = f(surface)
    f_q, grad_q = jax.vmap(jax.value_and_grad(f))(queries)
    l_fit = jnp.mean((f_q - targets) ** 2)
    l_surf = jnp.mean(jnp.abs(f_surface))  # pyright: ignore[reportArgumentType]  (flax's apply returns the output alone without mutable)
    # safe_norm: the gradient of |∇f| stays finite where ∇f vanishes (PAPER_NOTES §5).
    l_eik = jnp.mean((safe_norm(grad_q) - 1.0) ** 2)
    loss = l_fit + config.alpha_surf * l_surf + config.alpha_eik * l_eik
    return loss, jnp.stack([loss, l_fit, l_surf, l_eik])


def _init_state(config: UDFConfig) -> TrainState:
    key_init, _, _ = stream_keys(config.seed)
    _, params = init_siren(key_init, config.hidden_layers, config.width, config.omega0, config.output)
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=make_optimizer(config).init(params))


# One compiled program instead of an eager dispatch (and compile) per initialiser and
# optimiser leaf: the same values (jax.random is the same under jit), ~1 s less CPU a fit.
_init_state_jit = jax.jit(_init_state, static_argnums=0)


def init_state(config: UDFConfig) -> TrainState:
    """Step 0: the reference SIREN initialisation from ``config.seed`` and Adam's zero moments."""
    return _init_state_jit(config)


def step_loss(config: UDFConfig) -> Callable:
    """The loss the optimiser step differentiates, ``loss(params, surface=, queries=, targets=)
    -> (L, (L, L_fit, L_surf, L_eik))``, by ``config.step``: ``"autodiff"``: ``udf_loss`` on the
    flax SIREN (the input gradient by ``jax.vmap(jax.value_and_grad)``); ``"explicit"``:
    ``siren_grad.fused_udf_loss`` with the separate layout (a forward over the surface batch,
    one explicit value-and-gradient pass over the queries). Same maths; float32 rounding
    differs (tests/test_udf_fit.py, ``test_explicit_step_matches_autodiff``)."""
    if config.step == "explicit":
        from vger_jax.udf.siren_grad import fused_udf_loss

        return functools.partial(fused_udf_loss, config=config, layout="separate")
    return functools.partial(udf_loss, module=siren_for(config), config=config)


def make_train_step(
    module: Siren | None, optimizer: optax.GradientTransformation, weights, loss_fn: Callable | None = None
) -> Callable:
    """The pure optimiser step ``step(state, (surface, queries, targets)) -> (state, losses (4,))``.

    ``weights``: anything with ``alpha_surf`` and ``alpha_eik`` (a ``UDFConfig``, or a sweep's
    traced hyperparameters); the step has no Python state, so it scans, jits and vmaps.
    ``loss_fn`` (``step_loss``): the loss to differentiate in place of ``udf_loss`` on ``module``.
    """
    if loss_fn is None:
        if module is None:
            raise ValueError("make_train_step needs a module or a loss_fn")
        loss_fn = functools.partial(udf_loss, module=module, config=weights)
    grad_fn = jax.grad(loss_fn, has_aux=True)

    def step(state: TrainState, batch):
        surface, queries, targets = batch
        grads, losses = grad_fn(state.params, surface=surface, queries=queries, targets=targets)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), losses

    return step


def make_train_chunk(config: UDFConfig) -> Callable:
    """Returns jitted ``train_chunk(state, batches, targets) -> (state, losses (S, 4))``, its
    step's loss chosen by ``config.step`` (``step_loss``)."""
    step = make_train_step(None, make_optimizer(config), config, loss_fn=step_loss(config))

    def train_chunk(state, batches: Batches, targets):
        return jax.lax.scan(step, state, (batches.surface, batches.queries, targets))

    return jax.jit(train_chunk, donate_argnums=0)


def resolve_backend(config: UDFConfig) -> str:
    if config.nn_backend != "auto":
        return config.nn_backend
    return "kdtree" if jax.default_backend() == "cpu" else "brute"


@dataclasses.dataclass
class FitResult:
    """What ``fit_udf`` returns. ``history`` holds one row per step, columns LOSS_NAMES."""

    udf: UDF
    history: np.ndarray  # (steps, 4): loss, fit, surf, eik
    training_points: np.ndarray  # (N, 3) user units: the |P| points the field was fitted to
    transform: Similarity
    report: dict  # preprocessing counts, backend, timings, warnings, "safety" (SafetyReport.to_dict())
    safety: SafetyReport | None = None  # false/missed obstacles against the full input cloud
    safety_kept: SafetyReport | None = (
        None  # the same against the points the sparse-point filter kept (when it dropped any)
    )


def _fingerprint(config: UDFConfig, points: np.ndarray) -> dict:
    maths = {k: v for k, v in config.to_dict().items() if k not in ("steps_per_chunk", "checkpoint_every")}
    maths = json.loads(json.dumps(maths))  # the form it takes in meta.json (tuples become lists)
    return {"config": maths, "points_sha256": hashlib.sha256(np.ascontiguousarray(points).tobytes()).hexdigest()}


def _describe_difference(old: dict, new: dict) -> str:
    diffs = [f"{k}: {old['config'].get(k)!r} -> {v!r}" for k, v in new["config"].items() if old["config"].get(k) != v]
    if old.get("points_sha256") != new["points_sha256"]:
        diffs.append("the point cloud differs")
    return "; ".join(diffs) or "unknown difference"


class Checkpointer:
    """Train state + loss history in a folder; ``meta.json`` is written last and names the
    hashes of the other two files, so an interrupted write is never mistaken for a checkpoint."""

    def __init__(self, directory: Path, fingerprint: dict):
        self.directory = Path(directory)
        self.fingerprint = fingerprint

    @property
    def meta_path(self) -> Path:
        return self.directory / layout.CHECKPOINT_META_FILE

    def check_compatible(self) -> None:
        if not self.meta_path.is_file():
            return
        old = json.loads(self.meta_path.read_text())
        if old.get("fingerprint") != self.fingerprint:
            raise RunMismatchError(
                f"{self.directory} holds a checkpoint of a different run ({_describe_difference(old.get('fingerprint', {'config': {}}), self.fingerprint)}); "
                "choose another output folder or delete it"
            )

    def save(self, state: TrainState, history: np.ndarray) -> None:
        blob = serialization.to_bytes(jax.device_get(state))
        atomic_write_bytes(self.directory / layout.CHECKPOINT_STATE_FILE, blob)
        atomic_save_npz(self.directory / layout.CHECKPOINT_HISTORY_FILE, history=history)
        hist_blob = (self.directory / layout.CHECKPOINT_HISTORY_FILE).read_bytes()
        atomic_write_json(
            self.meta_path,
            {
                "format_version": CHECKPOINT_FORMAT,
                "fingerprint": self.fingerprint,
                "step": int(state.step),
                "state_sha256": hashlib.sha256(blob).hexdigest(),
                "history_sha256": hashlib.sha256(hist_blob).hexdigest(),
            },
        )

    def restore(self, template: TrainState) -> tuple[TrainState, np.ndarray] | None:
        if not self.meta_path.is_file():
            return None
        self.check_compatible()
        meta = json.loads(self.meta_path.read_text())
        blob = (self.directory / layout.CHECKPOINT_STATE_FILE).read_bytes()
        hist_blob = (self.directory / layout.CHECKPOINT_HISTORY_FILE).read_bytes()
        if (
            hashlib.sha256(blob).hexdigest() != meta["state_sha256"]
            or hashlib.sha256(hist_blob).hexdigest() != meta["history_sha256"]
        ):
            raise RunMismatchError(f"{self.directory}: checkpoint files do not match meta.json (corrupt)")
        state = serialization.from_bytes(jax.device_get(template), blob)
        with np.load(self.directory / layout.CHECKPOINT_HISTORY_FILE) as data:
            history = np.asarray(data["history"])
        return jax.tree.map(jnp.asarray, state), history


ProgressFn = Callable[[int, int, dict], None]


class PreparedPoints(NamedTuple):
    """What a fit is given, normalised: ``points`` (N, 3) float32, the |P| it trains on;
    ``full`` (M, 3) float64, the cloud they are drawn from (grid, full-cloud targets);
    ``given`` (K, 3) float64, every finite, confident point before the sparse-point filter
    (the truth of the safety report); ``transform`` world -> normalised; ``report``;
    ``kept_rows`` (M,) int: the rows of the input cloud the points of ``full`` come from (in
    their order), i.e. what the scan cleaning kept."""

    points: np.ndarray
    full: np.ndarray
    given: np.ndarray
    transform: Similarity
    report: dict
    kept_rows: np.ndarray


def prepare_points(cloud: PointCloud, config: UDFConfig) -> PreparedPoints:
    """The points of a fit (``PreparedPoints``).

    Preprocessing (``vger_jax.cloud.prepare_cloud``): drop non-finite points, the confidence
    filter in ``config``, normalisation to [-1, 1] (``given`` stops here), the sparse-point
    filter when ``config.outlier_factor`` is set and ``outlier_when`` asks for it
    (``outliers.sparse_filter_applies``) (``full``), subsampling to |P| (``points``).
    On an organised cloud (``cloud.grid``), ``config.smooth_factor`` and ``config.flying_factor``
    first smooth it and drop its flying pixels on the pixel grid (``vger_jax.cloud.flying``).
    The report holds the counts and the warnings (also issued with ``warnings.warn``).
    """
    report: dict = {"warnings": []}

    def warn(msg: str) -> None:
        report["warnings"].append(msg)
        warnings.warn(msg, stacklevel=4)

    full, transform, prep, kept_rows = prepare_cloud(
        cloud,
        return_rows=True,
        n_points=max(len(cloud), 1),
        confidence_threshold=config.confidence_threshold,
        confidence_percentile=config.confidence_percentile,
        method="uniform",
        seed=config.seed,
        flying_factor=config.flying_factor,
        flying_min_support=config.flying_min_support,
        smooth_factor=config.smooth_factor,
        smooth_fit=config.smooth_fit,
        flying_ramps=config.flying_ramps,
        flying_stretched=config.flying_stretched,
        carve_margin=config.carve_margin,
    )
    given = full
    if (
        prep["n_flying_dropped"] or prep["smoothed"] or prep["n_carved"]
    ):  # the safety truth: every finite point as given
        given = prepare_cloud(
            cloud,
            n_points=max(len(cloud), 1),
            confidence_threshold=config.confidence_threshold,
            confidence_percentile=config.confidence_percentile,
            seed=config.seed,
        )[0]
    organised = prep["n_finite"] < prep["n_input"]  # NaN/inf rows: the no-return pixels of a depth scan
    prep["nonfinite_rows"] = bool(organised)
    filtering = config.outlier_factor is not None and sparse_filter_applies(
        config.outlier_when, organised, cloud.grid is not None
    )
    prep["sparse_filter"] = bool(filtering)
    if filtering:
        assert config.outlier_factor is not None
        keep = sparse_point_mask(np.asarray(full.points), config.outlier_factor, config.outlier_min_neighbors)
        prep["n_sparse_dropped"] = int((~keep).sum())
        full = PointCloud(points=np.asarray(full.points)[keep], source=full.source)
        kept_rows = kept_rows[keep]
    prepared = subsample_cloud(full, config.n_points, method=config.subsample, seed=config.seed)
    prep.update(n_requested=int(config.n_points), subsample_method=config.subsample, n_output=len(prepared))
    report["preprocessing"] = prep
    points_np = np.asarray(prepared.points, np.float32)
    full_np = np.asarray(full.points, np.float64)
    given_np = np.asarray(given.points, np.float64)
    n = len(points_np)
    where = f" ({cloud.source})" if cloud.source else ""
    if n < config.n_points:
        warn(f"cloud{where} has {n} points after preprocessing; |P| = {config.n_points} was asked, using all {n}")
    if n < config.surface_batch:
        warn(
            f"cloud{where} has {n} points, fewer than the surface batch |B_s| = {config.surface_batch}: "
            "surface batches are drawn with replacement"
        )
    report["n_points"] = n
    report["surface_batch_with_replacement"] = n < config.surface_batch
    report["n_full_cloud"] = len(full_np)
    return PreparedPoints(points_np, full_np, given_np, transform, report, np.asarray(kept_rows))


def train_udf(
    state: TrainState,
    history: np.ndarray,
    points_np: np.ndarray,
    config: UDFConfig,
    *,
    backend: str,
    target_points: np.ndarray | None = None,
    after_chunk: Callable[[TrainState, np.ndarray, np.ndarray], None] | None = None,
) -> tuple[TrainState, np.ndarray, dict]:
    """The training core: runs ``state`` from its step to ``config.total_steps``.

    points_np (N, 3) normalised: the surface points batches are drawn from; target_points
    (M, 3) normalised: the points L_fit's exact distances are taken to (default points_np);
    history (steps so far, 4). Chunks of ``steps_per_chunk``
    steps run in one jitted scan; the next chunk's batches and exact targets are drawn while the
    current one trains. ``after_chunk(state, history, losses)`` is called after every chunk
    (the driver checkpoints and reports progress there). Returns (state, history, timings).
    """
    t_setup, c_setup = time.perf_counter(), time.process_time()
    points = jnp.asarray(points_np)
    target_np = points_np if target_points is None else np.asarray(target_points)
    kdtree = KDTreeTargets(target_np) if backend == "kdtree" else None
    target_dev = None if kdtree is not None else jnp.asarray(pad_target_points(target_np), jnp.float32)

    def targets_for(batches: Batches):
        if kdtree is not None:
            return jnp.asarray(kdtree(np.asarray(batches.queries)))
        return brute_targets(batches.queries, target_dev)

    total, chunk = config.total_steps, config.steps_per_chunk
    train_chunk = make_train_chunk(config)
    sample = jax.jit(sample_chunk, static_argnums=(1, 3))
    compiled: dict[int, Callable] = {}
    compile_s = train_s = compile_cpu_s = train_cpu_s = 0.0  # wall and process CPU time (all threads)
    step = start = int(state.step)
    if step < total:
        size = min(chunk, total - step)
        batches = sample(points, config, jnp.asarray(step, jnp.int32), size)
        targets = targets_for(batches)
    # the KD-tree, the sampler's compile and the first chunk's batches and targets
    setup_s, setup_cpu_s = time.perf_counter() - t_setup, time.process_time() - c_setup
    while step < total:
        if size not in compiled:
            t0, c0 = time.perf_counter(), time.process_time()
            compiled[size] = train_chunk.lower(state, batches, targets).compile()
            compile_s += time.perf_counter() - t0
            compile_cpu_s += time.process_time() - c0
        next_step = step + size
        t0, c0 = time.perf_counter(), time.process_time()
        if next_step < total:  # draw the next chunk while this one trains
            next_size = min(chunk, total - next_step)
            next_batches = sample(points, config, jnp.asarray(next_step, jnp.int32), next_size)
        state, losses = compiled[size](state, batches, targets)
        if next_step < total:
            next_targets = targets_for(next_batches)
        losses = np.asarray(losses)
        train_s += time.perf_counter() - t0
        train_cpu_s += time.process_time() - c0
        history = np.concatenate([history, losses])
        step = next_step
        if not np.all(np.isfinite(losses)):
            bad = int(np.argmax(~np.all(np.isfinite(losses), axis=1))) + step - len(losses)
            raise FloatingPointError(f"UDF fit diverged: non-finite loss at step {bad}")
        if after_chunk is not None:
            after_chunk(state, history, losses)
        if next_step < total:
            batches, targets, size = next_batches, next_targets, next_size
    timings = {
        "setup_s": setup_s,
        "setup_cpu_s": setup_cpu_s,
        "compile_s": compile_s,
        "train_s": train_s,
        "steps_per_s": (total - start) / train_s if train_s > 0 else None,
        "compile_cpu_s": compile_cpu_s,
        "train_cpu_s": train_cpu_s,
    }
    return state, history, timings


def fit_udf(
    cloud: PointCloud,
    config: UDFConfig | None = None,
    *,
    checkpoint_dir: str | Path | None = None,
    progress_fn: ProgressFn | None = None,
    on_chunk: Callable[[int, np.ndarray], None] | None = None,
    safety: SafetyThresholds | None = SafetyThresholds(),
) -> FitResult:
    """Fits a SIREN UDF to ``cloud`` (user units) and returns it with its loss history.

    Preprocessing: ``prepare_points``. With ``checkpoint_dir`` the train state is saved every
    ``config.checkpoint_every`` chunks (and at least every 30 s) and a later call with the same
    cloud and config resumes from it.
    ``progress_fn(step, total_steps, scalars)`` is called after each chunk with the last step's
    losses (``scalars``: a dict keyed by LOSS_NAMES); ``on_chunk(step, losses)`` with the
    chunk's losses (S, 4).

    ``config.far_field == "grid"``: the exact distances from the full cloud to a grid's nodes
    are computed first (``grid.distance_grid``) and stored in the UDF. ``config.targets ==
    "cloud"``: L_fit's targets are distances to the full cloud instead of the |P| points.
    ``safety``: the false/missed-obstacle report against the full cloud
    (``safety.field_safety``) goes into ``FitResult.safety`` and ``report["safety"]``; when the
    sparse-point filter dropped points, the same against the kept points goes into
    ``FitResult.safety_kept`` and ``report["safety_kept"]``; None skips both.
    """
    config = (config or UDFConfig()).resolved_for(cloud)  # a concrete grid_guard_lower for this cloud
    t0, c0 = time.perf_counter(), time.process_time()
    points_np, full_np, given_np, transform, report, _ = prepare_points(cloud, config)
    report["grid_guard_lower"] = config.grid_guard_lower
    prepare_s, prepare_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    backend = resolve_backend(config)
    report["nn_backend"] = backend
    report["device"] = str(jax.devices()[0])

    t0, c0 = time.perf_counter(), time.process_time()
    state = init_state(config)
    jax.block_until_ready(state)
    init_s, init_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    history = np.zeros((0, len(LOSS_NAMES)), np.float32)
    ckpt = None
    if checkpoint_dir is not None:
        ckpt = Checkpointer(Path(checkpoint_dir), _fingerprint(config, points_np))
        restored = ckpt.restore(state)
        if restored is not None:
            state, history = restored
            report["resumed_from_step"] = int(state.step)

    total = config.total_steps
    chunks_done = 0
    last_save = time.perf_counter()

    def after_chunk(state: TrainState, history: np.ndarray, losses: np.ndarray) -> None:
        nonlocal chunks_done, last_save
        chunks_done += 1
        step = int(state.step)
        if ckpt is not None and (
            chunks_done % config.checkpoint_every == 0
            or step >= total
            or time.perf_counter() - last_save > CHECKPOINT_SECONDS
        ):
            ckpt.save(state, history)
            last_save = time.perf_counter()
        if progress_fn is not None:
            progress_fn(step, total, dict(zip(LOSS_NAMES, map(float, losses[-1]))))
        if on_chunk is not None:
            on_chunk(step, losses)

    grid, grid_s, grid_cpu_s = None, 0.0, 0.0
    if config.far_field == "grid":
        t0, c0 = time.perf_counter(), time.process_time()
        grid = jnp.asarray(distance_grid(full_np, config.grid_resolution, config.grid_half_width))
        grid_s, grid_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    state, history, timings = train_udf(
        state,
        history,
        points_np,
        config,
        backend=backend,
        target_points=full_np if config.targets == "cloud" else None,
        after_chunk=after_chunk,
    )
    report["timings"] = {
        "prepare_s": prepare_s,
        "prepare_cpu_s": prepare_cpu_s,
        "init_s": init_s,
        "init_cpu_s": init_cpu_s,
        **timings,
        "grid_s": grid_s,
        "grid_cpu_s": grid_cpu_s,
    }
    report["steps"] = total
    report["epochs"] = total / config.steps_per_epoch
    udf = UDF(
        params=state.params,
        center=jnp.asarray(transform.center, jnp.float32),
        scale=jnp.asarray(transform.scale, jnp.float32),
        config=config,
        grid=grid,
    )
    safety_report = safety_kept = None
    if safety is not None:
        t0, c0 = time.perf_counter(), time.process_time()
        safety_report = field_safety(
            udf.normalized, given_np, center=transform.center, scale=transform.scale, thresholds=safety
        )
        report["safety"] = safety_report.to_dict()
        if len(full_np) < len(given_np):
            # The filter's dropped points are obstacles to the given cloud (flying pixels among
            # them: what the filter is for); against the kept cloud they are not.
            safety_kept = field_safety(
                udf.normalized, full_np, center=transform.center, scale=transform.scale, thresholds=safety
            )
            report["safety_kept"] = safety_kept.to_dict()
        report["timings"]["safety_s"] = time.perf_counter() - t0
        report["timings"]["safety_cpu_s"] = time.process_time() - c0
    return FitResult(
        udf=udf,
        history=history,
        training_points=transform.to_world(points_np).astype(np.float32),
        transform=transform,
        report=report,
        safety=safety_report,
        safety_kept=safety_kept,
    )
