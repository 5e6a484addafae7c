"""``vger fit``: a point cloud file in, a trained UDF folder out.

compute ``fit_udf`` (``vger_jax.udf``, a ``FitResult``) and ``fit_metrics`` -> render
``render_fit_figure`` -> write ``write_fit_folder``; ``fit_command`` chains them under the
run-folder lock.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import numpy as np

from vger_jax.cloud import default_cloud_path, load_cloud
from vger_jax.layout import FitFolder
from vger_jax.progress import ProgressBar
from vger_jax.storage import LOCK_FILE, atomic_write_bytes, atomic_write_json, holds_files, run_folder_lock
from vger_jax.tracking import HistoryWriter, tensorboard_writer
from vger_jax.udf import (
    FitResult,
    SafetyReport,
    SafetyThresholds,
    UDFConfig,
    fit_udf,
    safety_markers,
    safety_summary,
    udf_accuracy,
)
from vger_jax.udf.train import LOSS_NAMES
from vger_jax.viz.figures import figure_png
from vger_jax.viz.udf_figures import FIT_FIGURE_DPI, fit_figure

SYNTHETIC_NOTE = (
    "synthetic: the embedded default cloud is sampled from analytic primitives, not reconstructed by a real model"
)


def fit_progress(writer=None) -> ProgressBar:
    """The ``progress_fn`` the fit commands pass to ``fit_udf``: a bar with the loss terms,
    quiet when stderr is not a terminal; ``writer`` (``tracking.tensorboard_writer``) gets the
    loss terms as TensorBoard scalars."""
    return ProgressBar("fit UDF", postfix=("loss", "fit"), writer=writer, tag_prefix="fit/")


def fit_history(out) -> HistoryWriter:
    """``history.csv`` of the fit in ``out`` (one row per step, the loss terms): pass its
    ``on_chunk`` to ``fit_udf``; a resumed fit continues it without duplicated rows."""
    return HistoryWriter(FitFolder(out).history, LOSS_NAMES)


def _check_out_dir(out: Path) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a folder")
    folder = FitFolder(out)
    ours = folder.checkpoint.meta.is_file()
    only_history = all(p.name in (folder.history.name, LOCK_FILE) for p in out.iterdir())  # stopped before a checkpoint
    if not ours and not only_history and holds_files(out):
        raise FileExistsError(
            f"{out} already holds files that are not a `vger fit` run; choose an empty or new --out folder"
        )


def fit_metrics(
    result: FitResult, config: UDFConfig, *, cloud: str, preset: str, synthetic: bool, wall_s: float
) -> dict:
    """The ``metrics.json`` record of a fit: settings, loss curve, held-out accuracy, timings."""
    history = result.history
    return {
        "cloud": cloud,
        "synthetic": synthetic,
        **({"note": SYNTHETIC_NOTE} if synthetic else {}),
        "preset": preset,
        "config": result.udf.config.to_dict(),  # as the fit settled it for this cloud (UDFConfig.resolved_for)
        "steps": config.total_steps,
        "epochs": result.report["epochs"],
        "report": result.report,
        "wall_s": wall_s,
        "accuracy": udf_accuracy(result.udf, result.training_points),
        "final_loss": dict(zip(LOSS_NAMES, map(float, history[-1]))),
        "loss_curve": {name: history[:, i].tolist() for i, name in enumerate(LOSS_NAMES)},
    }


@jax.jit
def _field_at(udf, x):
    return udf(x)


def render_fit_figure(result: FitResult, title: str):
    """Field slices with the training points and the safety report's false and missed
    obstacles (``safety_markers``), and the loss curve (``fit.png``). The field is evaluated
    jitted (one compile for the three slices; eagerly, op by op, it cost 3 s more CPU)."""
    markers = safety_markers(result.safety) if result.safety is not None else None
    field = functools.partial(_field_at, result.udf)
    return fit_figure(field, result.training_points, result.history, title=title, markers=markers)


def safety_report_of(metrics: dict, key: str = "safety") -> SafetyReport | None:
    """The fit's ``SafetyReport`` from its metrics record (``report[key]``: ``"safety"``,
    against every finite input point, or ``"safety_kept"``, against the points the sparse-point
    filter kept; the marked points are not stored, so they come back empty), or None when the
    fit had none."""
    record = metrics.get("report", {}).get(key)
    if not record:
        return None
    names = {f.name for f in dataclasses.fields(SafetyReport)}
    kwargs = {k: v for k, v in record.items() if k in names}
    kwargs.update(
        thresholds=SafetyThresholds(**record["thresholds"]),
        false_points=np.zeros((0, 3)),
        missed_points=np.zeros((0, 3)),
    )
    for k in ("worst_under_read_at", "worst_over_read_at"):
        kwargs[k] = tuple(kwargs[k])
    return SafetyReport(**kwargs)


def write_fit_folder(out, result: FitResult, figure, metrics: dict) -> Path:
    """Writes the UDF (udf.json, udf_params.msgpack, training_points.npz), ``fit.png`` and
    ``metrics.json`` (last: it marks a finished fit) into ``out``; each file atomically."""
    folder = FitFolder(out)
    png = figure_png(figure, dpi=FIT_FIGURE_DPI)
    result.udf.save(folder.root, training_points=result.training_points)
    atomic_write_bytes(folder.figure, png)
    atomic_write_json(folder.metrics, metrics)
    return folder.root


def fit_command(
    cloud: Path,
    out: Path,
    *,
    preset: str = "quick",
    steps: int | None = None,
    seed: int = 0,
    progress: bool = True,
    tensorboard=None,
    **config_overrides,
) -> dict:
    """Fits a UDF to ``cloud`` and writes into ``out``: the UDF (udf.json, udf_params.msgpack,
    training_points.npz), checkpoint/ (resume state), metrics.json and fit.png.

    Re-running with the same cloud and settings resumes an interrupted fit (or, when finished,
    rewrites the report); a folder holding a different run is refused, and so is a folder
    another process is writing (``RunFolderBusy``, at once). history.csv gets one row per step
    (resumed without duplicates); ``tensorboard``: a folder for TensorBoard scalars of the loss
    terms (needs tensorboardX).
    Returns the metrics dictionary.
    """
    cloud_path, out = Path(cloud), Path(out)
    overrides = dict(config_overrides, seed=seed)
    if steps is not None:
        overrides["steps"] = steps
    config = UDFConfig.preset(preset, **overrides)
    with run_folder_lock(out):
        pc = load_cloud(cloud_path)
        _check_out_dir(out)
        synthetic = cloud_path.resolve() == default_cloud_path().resolve()
        writer = None
        if tensorboard is not None:
            try:
                writer = tensorboard_writer(tensorboard)
            except ImportError as err:
                from vger_jax.host.adapters import MissingPackageError

                raise MissingPackageError(f"tensorboard folder {tensorboard}: {err}") from err
        t0 = time.perf_counter()
        bar = fit_progress(writer) if progress or writer is not None else None
        if bar is not None and not progress:
            bar.disable = True
        with fit_history(out) as history:
            try:
                result = fit_udf(
                    pc,
                    config,
                    checkpoint_dir=FitFolder(out).checkpoint.root,
                    progress_fn=bar,
                    on_chunk=history.on_chunk,
                )
            finally:
                if writer is not None:
                    writer.close()
        metrics = fit_metrics(
            result, config, cloud=str(cloud_path), preset=preset, synthetic=synthetic, wall_s=time.perf_counter() - t0
        )
        title = f"UDF of {cloud_path.name}" + (" (synthetic default cloud)" if synthetic else "")
        write_fit_folder(out, result, render_fit_figure(result, title), metrics)
    return metrics


def summarize_fit(metrics: dict, out: Path) -> str:
    acc = metrics["accuracy"]["training_distribution"]["all"]
    t = metrics["report"]["timings"]
    lines = [
        f"fitted UDF: {out}",
        f"  steps {metrics['steps']}  ({metrics['report']['n_points']} points, backend {metrics['report']['nn_backend']})",
        f"  held-out |f - d| (training distribution, normalised units): mean {acc['mean']:.4f}  "
        f"median {acc['median']:.4f}  p90 {acc['p90']:.4f}",
        f"  compile {t['compile_s']:.1f} s, train {t['train_s']:.1f} s"
        + (f" ({t['steps_per_s']:.1f} steps/s)" if t["steps_per_s"] else ""),
        f"  files: {' '.join(FitFolder.FILES)}",
    ]
    safety = safety_report_of(metrics)
    lines.append("  " + (safety_summary(safety) if safety is not None else "field safety: not measured"))
    prep = metrics["report"].get("preprocessing", {})
    kept = safety_report_of(metrics, "safety_kept")
    if kept is not None:
        dropped = []
        if prep.get("n_flying_dropped"):
            dropped.append(f"the flying-pixel filter {prep['n_flying_dropped']}")
        if prep.get("n_carved"):
            dropped.append(f"free-space carving {prep['n_carved']}")
        if prep.get("n_sparse_dropped"):
            dropped.append(f"the sparse-point filter {prep['n_sparse_dropped']}")
        lines.append(
            f"  of {prep.get('n_confident')} points, {', '.join(dropped)} dropped "
            "(flying pixels, outliers); the missed obstacles above count them. Against the kept points: "
            + safety_summary(kept)
        )
    levels = [v for v in prep.get("depth_levels") or [] if v.get("quantized")]
    if levels:
        lines.append(
            f"  depth levels (a quantized sensor): {len(levels)} of {len(prep['depth_levels'])} view(s), "
            f"{min(v['levels'] for v in levels)}-{max(v['levels'] for v in levels)} levels, one level "
            f"{min(v['step_min'] for v in levels):.3g}-{max(v['step_max'] for v in levels):.3g} (cloud units); "
            "the flying-pixel filter keeps returns one level off their neighbours"
        )
    if metrics.get("synthetic"):
        lines.append("  (" + SYNTHETIC_NOTE + ")")
    return "\n".join(lines)


__all__ = [
    "SYNTHETIC_NOTE",
    "fit_command",
    "fit_metrics",
    "render_fit_figure",
    "safety_report_of",
    "summarize_fit",
    "write_fit_folder",
]
