"""``vger fit``: a point cloud file in, a trained UDF folder out."""

from __future__ import annotations

import time
from pathlib import Path


from vger_jax.cloud import default_cloud_path
from vger_jax.storage import atomic_write_json

SYNTHETIC_NOTE = ("synthetic: the embedded default cloud is sampled from analytic primitives, "
                  "not reconstructed by a real model")


def _check_out_dir(out: Path) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a folder")
    ours = (out / "checkpoint" / "meta.json").is_file()
    if not ours and any(out.iterdir()):
        raise FileExistsError(
            f"{out} already holds files that are not a `vger fit` run; choose an empty or new --out folder")


def _tqdm_progress():
    """A ``fit_udf`` progress_fn drawing a tqdm bar (closed when the last step is reported)."""
    from tqdm.auto import tqdm

    bar = None

    def progress_fn(step: int, total: int, scalars: dict) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc="fit UDF", unit="step", dynamic_ncols=True)
        bar.update(step - bar.n)
        bar.set_postfix(loss=f"{scalars['loss']:.2e}", fit=f"{scalars['fit']:.1e}")
        if step >= total:
            bar.close()

    return progress_fn


def fit_command(cloud: Path, out: Path, *, preset: str = "quick", steps: int | None = None, seed: int = 0,
                progress: bool = True, **config_overrides) -> dict:
    """Fits a UDF to ``cloud`` and writes into ``out``: the UDF (udf.json, udf_params.msgpack,
    training_points.npz), checkpoint/ (resume state), metrics.json and fit.png.

    Re-running with the same cloud and settings resumes an interrupted fit (or, when finished,
    rewrites the report); a folder holding a different run is refused.
    Returns the metrics dictionary.
    """
    from vger_jax.cloud import load_cloud
    from vger_jax.udf import UDFConfig, fit_udf, udf_accuracy
    from vger_jax.viz.udf_figures import plot_fit

    cloud_path, out = Path(cloud), Path(out)
    overrides = dict(config_overrides, seed=seed)
    if steps is not None:
        overrides["steps"] = steps
    config = UDFConfig.preset(preset, **overrides)
    pc = load_cloud(cloud_path)
    _check_out_dir(out)
    synthetic = cloud_path.resolve() == default_cloud_path().resolve()

    t0 = time.perf_counter()
    result = fit_udf(pc, config, checkpoint_dir=out / "checkpoint", progress_fn=_tqdm_progress() if progress else None)
    fit_s = time.perf_counter() - t0
    accuracy = udf_accuracy(result.udf, result.training_points)
    result.udf.save(out, training_points=result.training_points)
    title = f"UDF of {cloud_path.name}" + (" (synthetic default cloud)" if synthetic else "")
    plot_fit(result.udf, result.training_points, result.history, out / "fit.png", title=title)
    history = result.history
    metrics = {
        "cloud": str(cloud_path),
        "synthetic": synthetic,
        **({"note": SYNTHETIC_NOTE} if synthetic else {}),
        "preset": preset,
        "config": config.to_dict(),
        "steps": config.total_steps,
        "epochs": result.report["epochs"],
        "report": result.report,
        "wall_s": fit_s,
        "accuracy": accuracy,
        "final_loss": dict(zip(("loss", "fit", "surf", "eik"), map(float, history[-1]))),
        "loss_curve": {name: history[:, i].tolist() for i, name in enumerate(("loss", "fit", "surf", "eik"))},
    }
    atomic_write_json(out / "metrics.json", metrics)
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
        f"  files: udf.json udf_params.msgpack training_points.npz metrics.json fit.png checkpoint/",
    ]
    if metrics.get("synthetic"):
        lines.append("  (" + SYNTHETIC_NOTE + ")")
    return "\n".join(lines)
