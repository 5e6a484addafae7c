"""A sweep's results as a table: one row per run, a summary per grid point (mean and spread
over seeds), CSV and JSON forms, and figures (a heatmap for a 2-D grid, lines otherwise).

Figures are ``matplotlib.figure.Figure`` objects built without pyplot; ``plot_heatmap`` and
``plot_lines`` draw onto any Axes (a notebook's pyplot axes included).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import math
from typing import Any, Sequence

import numpy as np

from vger_jax.sweep.engine import FAILED, OK, GroupResult, RunResult
from vger_jax.sweep.grid import Run, varying_axes

# What each metric means, for tables and axis labels.
METRIC_LABELS = {
    "field_mae": "held-out |f - d|, near surface (normalised)",
    "field_mae_box": "held-out |f - d|, uniform in box (normalised)",
    "eikonal_abs": "held-out mean | |grad f| - 1 |",
    "final_loss": "final loss",
    "final_fit": "final L_fit",
    "final_surf": "final L_surf",
    "final_eik": "final L_eik",
    "first_nonfinite_step": "first non-finite step",
    "success_rate": "success rate",
    "collision_rate": "collision rate",
    "reached_rate": "reached rate",
    "min_clearance": "min clearance",
    "mean_clearance": "mean clearance",
    "mean_path_length": "mean path length",
    "mean_path_ratio": "path length / straight line",
}


@dataclasses.dataclass
class SweepResult:
    """Everything a sweep produced.

    kind: "udf" or "policy"; grid: {name: values} (typed, in order); seeds; runs: every
    (grid point, seed) in order; groups: one ``GroupResult`` per shape-sharing group;
    metric_names: the metrics of this kind; primary: (metric, "min" | "max") defining the best
    configuration; meta: settings and data description (JSON-able).
    """

    kind: str
    grid: dict[str, list]
    seeds: list[int]
    runs: list[Run]
    groups: list[GroupResult]
    metric_names: tuple[str, ...]
    primary: tuple[str, str]
    meta: dict = dataclasses.field(default_factory=dict)

    # ----- per run
    def result_of(self) -> dict[int, tuple[int, RunResult]]:
        """{run index: (group index, result)}."""
        out = {}
        for g in self.groups:
            for i, r in zip(g.run_indices, g.results):
                out[i] = (g.index, r)
        return out

    def rows(self) -> list[dict]:
        """One dict per run: run, group, seed, the grid's values, status, reason, metrics."""
        by_run = self.result_of()
        rows = []
        for run in self.runs:
            group, result = by_run.get(run.index, (None, RunResult(FAILED, "not run", {})))
            row = {"run": run.index, "group": group, "seed": run.seed, **run.values,
                   "status": result.status, "reason": result.reason}
            row.update({m: result.metrics.get(m) for m in self.metric_names})
            rows.append(row)
        return rows

    @property
    def n_failed(self) -> int:
        return sum(r["status"] != OK for r in self.rows())

    # ----- per grid point
    def summary(self) -> list[dict]:
        """One dict per grid point: its values, n_runs, n_ok, the failure reasons, and
        ``<metric>_mean`` / ``<metric>_std`` over the seeds that succeeded (None if none)."""
        points: dict[tuple, list[dict]] = {}
        for row in self.rows():
            points.setdefault(tuple(row[k] for k in self.grid), []).append(row)
        out = []
        for values, rows in points.items():
            ok = [r for r in rows if r["status"] == OK]
            entry = {**dict(zip(self.grid, values)), "n_runs": len(rows), "n_ok": len(ok),
                     "failures": sorted({r["reason"] for r in rows if r["status"] != OK})}
            for m in self.metric_names:
                vals = [r[m] for r in ok if r[m] is not None]
                entry[f"{m}_mean"] = float(np.mean(vals)) if vals else None
                entry[f"{m}_std"] = float(np.std(vals)) if vals else None
            out.append(entry)
        return out

    def best(self) -> dict | None:
        """The summary row with the best mean primary metric (None when every run failed)."""
        metric, sense = self.primary
        rows = [r for r in self.summary() if r[f"{metric}_mean"] is not None]
        if not rows:
            return None
        key = lambda r: r[f"{metric}_mean"]
        return min(rows, key=key) if sense == "min" else max(rows, key=key)

    def mean_array(self, metric: str, axes: Sequence[str]) -> np.ndarray:
        """Mean over seeds of ``metric`` on the grid of ``axes`` (each of the grid's names with
        its values in order); NaN where every seed failed. Every other grid name must have a
        single value."""
        others = [k for k in self.grid if k not in axes and len(self.grid[k]) > 1]
        if others:
            raise ValueError(f"mean_array over {list(axes)} leaves varying settings {others}; include them")
        arr = np.full([len(self.grid[a]) for a in axes], np.nan)
        for row in self.summary():
            idx = tuple(self.grid[a].index(row[a]) for a in axes)
            v = row[f"{metric}_mean"]
            arr[idx] = np.nan if v is None else v
        return arr

    # ----- serialised forms
    def to_csv(self) -> str:
        """The rows as CSV text (empty cells for missing metrics)."""
        rows = self.rows()
        fields = ["run", "group", "seed", *self.grid, "status", "reason", *self.metric_names]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in fields})
        return buf.getvalue()

    def to_json(self) -> dict:
        best = self.best()
        timings = [{"group": g.index, "key": g.key, "runs": len(g.run_indices), "compile_s": g.compile_s,
                    "run_s": g.run_s, "error": g.error, "info": g.info} for g in self.groups]
        return {"kind": self.kind, "grid": self.grid, "seeds": self.seeds, "metrics": list(self.metric_names),
                "metric_labels": {m: METRIC_LABELS.get(m, m) for m in self.metric_names},
                "primary_metric": {"name": self.primary[0], "best": self.primary[1]},
                "n_runs": len(self.runs), "n_failed": self.n_failed, "n_groups": len(self.groups),
                "best": best, "groups": timings, "summary": self.summary(), "runs": self.rows(), **self.meta}


# ---------------------------------------------------------------------------- figures


def _is_numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _log_scale(values: Sequence[Any]) -> bool:
    return _is_numeric(values) and all(v > 0 for v in values) and max(values) / min(values) >= 10


def _tick(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def plot_heatmap(ax, result: SweepResult, metric: str, x: str | None = None, y: str | None = None,
                 cmap: str = "viridis", annotate: bool = True):
    """Heatmap of the seed-mean ``metric`` over grid names ``x`` (columns) and ``y`` (rows)
    (default: the two varying names). Cells where every seed failed are grey with "failed".
    Returns the image (for a colour bar)."""
    axes = varying_axes(result.grid)
    if x is None or y is None:
        if len(axes) != 2:
            raise ValueError(f"a heatmap needs two varying grid settings, the grid varies {axes}")
        y, x = axes if y is None and x is None else (y or axes[0], x or axes[1])
    arr = result.mean_array(metric, [y, x])
    masked = np.ma.masked_invalid(arr)
    import matplotlib

    colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.8")
    limits = dict(vmin=0.0, vmax=1.0) if metric.endswith("_rate") else {}  # rates on one fixed scale
    image = ax.imshow(masked, cmap=colormap, origin="lower", aspect="auto", **limits)
    ax.set_xticks(range(len(result.grid[x])), [_tick(v) for v in result.grid[x]])
    ax.set_yticks(range(len(result.grid[y])), [_tick(v) for v in result.grid[y]])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    if annotate:
        lo, hi = image.get_clim()
        mid = 0.5 * (lo + hi)
        for (i, j), v in np.ndenumerate(arr):
            text = "failed" if not np.isfinite(v) else f"{v:.3g}"
            color = "black" if not np.isfinite(v) or v > mid else "white"
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=color)
    return image


def plot_lines(ax, result: SweepResult, metric: str, x: str | None = None, max_lines: int = 10) -> None:
    """The seed-mean ``metric`` (± std over seeds) against grid name ``x`` (default: the first
    varying one), one line per combination of the other varying names (at most ``max_lines``).
    With no varying name, the metric of every run against its seed."""
    axes = varying_axes(result.grid)
    ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    if not axes:
        rows = [r for r in result.rows() if r[metric] is not None]
        ax.plot([r["seed"] for r in rows], [r[metric] for r in rows], "o")
        ax.set_xlabel("seed")
        return
    x = x or axes[0]
    others = [a for a in axes if a != x]
    xs = result.grid[x]
    positions = list(xs) if _is_numeric(xs) else list(range(len(xs)))
    summary = result.summary()
    combos = list(itertools.product(*(result.grid[o] for o in others)))
    for combo in combos[:max_lines]:
        label = ", ".join(f"{o}={_tick(v)}" for o, v in zip(others, combo)) or None
        mean, std = [], []
        for v in xs:
            row = next(r for r in summary if r[x] == v and all(r[o] == c for o, c in zip(others, combo)))
            m, s = row[f"{metric}_mean"], row[f"{metric}_std"]
            mean.append(np.nan if m is None else m)
            std.append(np.nan if s is None else s)
        ax.errorbar(positions, mean, yerr=std, marker="o", capsize=3, label=label)
    if len(combos) > max_lines:
        ax.text(0.01, 0.01, f"first {max_lines} of {len(combos)} lines", transform=ax.transAxes, fontsize=7)
    if not _is_numeric(xs):
        ax.set_xticks(positions, [_tick(v) for v in xs])
    elif _log_scale(xs):
        ax.set_xscale("log")
    ax.set_xlabel(x)
    if others:
        ax.legend(fontsize=7)


def sweep_figure(result: SweepResult, metrics: Sequence[str] | None = None, title: str | None = None):
    """A figure with one panel per metric: heatmaps for a grid that varies two settings,
    lines otherwise. Failed grid points are marked (grey "failed" cells, gaps in lines)."""
    from matplotlib.figure import Figure

    metrics = list(metrics or result.metric_names)
    heat = len(varying_axes(result.grid)) == 2
    cols = len(metrics) if len(metrics) <= 3 else (2 if len(metrics) == 4 else 3)
    rows = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.6 * rows), layout="constrained")
    for k, metric in enumerate(metrics):
        ax = fig.add_subplot(rows, cols, k + 1)
        if heat:
            image = plot_heatmap(ax, result, metric)
            fig.colorbar(image, ax=ax, shrink=0.85)
        else:
            plot_lines(ax, result, metric)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def figure_png(fig, dpi: int = 110) -> bytes:
    """PNG bytes of a Figure (Agg canvas; no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()
