"""A sweep's results as a table: one row per run, a summary per grid point (mean and spread
over seeds), CSV and JSON forms. Its figures are in ``vger_jax.viz.sweep_figures``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from collections.abc import Sequence

import numpy as np

from vger_jax.sweep.engine import FAILED, OK, GroupResult, RunResult
from vger_jax.sweep.grid import Run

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
            row = {
                "run": run.index,
                "group": group,
                "seed": run.seed,
                **run.values,
                "status": result.status,
                "reason": result.reason,
            }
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
            entry = {
                **dict(zip(self.grid, values)),
                "n_runs": len(rows),
                "n_ok": len(ok),
                "failures": sorted({r["reason"] for r in rows if r["status"] != OK}),
            }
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
        timings = [
            {
                "group": g.index,
                "key": g.key,
                "runs": len(g.run_indices),
                "compile_s": g.compile_s,
                "run_s": g.run_s,
                "error": g.error,
                "info": g.info,
            }
            for g in self.groups
        ]
        return {
            "kind": self.kind,
            "grid": self.grid,
            "seeds": self.seeds,
            "metrics": list(self.metric_names),
            "metric_labels": {m: METRIC_LABELS.get(m, m) for m in self.metric_names},
            "primary_metric": {"name": self.primary[0], "best": self.primary[1]},
            "n_runs": len(self.runs),
            "n_failed": self.n_failed,
            "n_groups": len(self.groups),
            "best": best,
            "groups": timings,
            "summary": self.summary(),
            "runs": self.rows(),
            **self.meta,
        }
