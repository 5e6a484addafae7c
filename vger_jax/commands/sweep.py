"""``vger sweep udf|policy``: a hyperparameter grid × seeds in as few compiles as shapes allow,
a table (CSV + JSON) and a figure, resumable.

Folder layout (``out``):

* ``sweep_spec.json``: what the sweep is (kind, grid, seeds, base settings, data identity);
  written first. A re-run with the same spec resumes; a different one is refused.
* ``groups/group_NNN.json``: one file per finished shape-sharing group, written atomically as
  soon as the group finishes; a re-run skips the groups found here.
* ``sweep.csv`` (one row per run), ``sweep.png`` (heatmaps for a 2-D grid, lines otherwise)
  and ``sweep.json`` (everything, incl. the per-grid-point summary and the best point),
  written when every group is done; ``sweep.json`` last.

A failed configuration (non-finite loss or states, an invalid combination, an exception in
its group) is a row with status "failed" and the reason; the sweep carries on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax

from vger_jax import layout
from vger_jax.cloud import default_cloud_path, load_cloud
from vger_jax.policy.guidance import GuidanceConfig
from vger_jax.storage import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    holds_files,
    run_folder_lock,
    to_json,
)
from vger_jax.sweep.engine import OK, Group, GroupResult
from vger_jax.sweep.grid import SweepGridError, seed_list
from vger_jax.sweep.policy import scene_problem, udf_problem
from vger_jax.sweep.runner import KINDS, as_grid, mesh_sweep_fn, policy_sweep, udf_sweep
from vger_jax.sweep.table import SweepResult
from vger_jax.sweep.udf import HeldOut
from vger_jax.tracking import HistoryWriter
from vger_jax.udf.config import UDFConfig
from vger_jax.viz.figures import figure_png
from vger_jax.viz.sweep_figures import sweep_figure

SPEC_FILE = layout.SWEEP_SPEC_FILE
GROUPS_DIR = layout.SWEEP_GROUPS_DIR
CSV_FILE = layout.SWEEP_CSV_FILE
JSON_FILE = layout.SWEEP_JSON_FILE
FIGURE_FILE = layout.SWEEP_FIGURE_FILE
FORMAT_VERSION = 1
HISTORY_COLUMNS = ("runs", "ok", "failed", "compile_s", "run_s")  # history.csv, one row per finished group
FIGURE_DPI = 110

SYNTHETIC_NOTE = (
    "synthetic: the data are the embedded default cloud or a synthetic scene (analytic primitives), "
    "not a reconstruction by a real model"
)
# Metrics shown in the figure, per kind.
FIGURE_METRICS = {
    "udf": ("field_mae", "field_mae_box", "final_loss"),
    "policy": ("success_rate", "collision_rate", "min_clearance", "mean_path_ratio"),
}


class SweepMismatchError(ValueError):
    """An output folder that holds a different sweep (or files that are not a sweep)."""


# ---------------------------------------------------------------------------- the folder


def _canonical(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, numpy scalars Python ones)."""
    return json.loads(to_json(obj))


def _differences(old: Mapping, new: Mapping, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += _differences(a, b, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}: {json.dumps(a)} -> {json.dumps(b)}")
    return out


class SweepStore:
    """A sweep's output folder: the spec, and one file per finished group (atomic writes).

    ``open()`` refuses a folder that holds another sweep (``SweepMismatchError``, listing the
    differences) or other files, and writes the spec. retry_failed: groups that raised are
    evaluated again instead of being skipped.
    """

    def __init__(self, out: str | Path, spec: Mapping, *, retry_failed: bool = False):
        self.out = Path(out)
        self.spec = _canonical(dict(spec, format="vger_jax.sweep", format_version=FORMAT_VERSION))
        self.spec_sha256 = hashlib.sha256(json.dumps(self.spec, sort_keys=True).encode()).hexdigest()
        self.retry_failed = retry_failed
        self.resumed_groups = 0

    @property
    def spec_path(self) -> Path:
        return self.out / SPEC_FILE

    def group_path(self, group: Group) -> Path:
        return layout.SweepFolder(self.out).group(group.index)

    def open(self) -> None:
        out = self.out
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"{out} exists and is not a folder")
        if self.spec_path.is_file():
            try:
                old = json.loads(self.spec_path.read_text())
            except json.JSONDecodeError as err:
                raise SweepMismatchError(f"{self.spec_path}: corrupt JSON ({err}); delete the folder") from err
            if old != self.spec:
                diff = "; ".join(_differences(old, self.spec)) or "unknown difference"
                raise SweepMismatchError(
                    f"{out} holds a different sweep ({diff}); choose another --out folder or delete this one"
                )
            return
        if holds_files(out):
            raise FileExistsError(
                f"{out} already holds files that are not a `vger sweep`; choose an empty or new --out folder"
            )
        atomic_write_json(self.spec_path, self.spec)

    def finished(self, group: Group) -> GroupResult | None:
        path = self.group_path(group)
        if not path.is_file():
            return None
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError:
            return None  # cannot happen with atomic writes; evaluate the group again
        if stored.get("spec_sha256") != self.spec_sha256:
            return None
        result = GroupResult.from_dict(stored["result"])
        if result.run_indices != [r.index for r in group.runs]:
            return None
        if self.retry_failed and result.error is not None:
            return None
        self.resumed_groups += 1
        return result

    def save(self, group: Group, result: GroupResult) -> None:
        atomic_write_json(self.group_path(group), {"spec_sha256": self.spec_sha256, "result": result.to_dict()})
        # history.csv: one row per finished group, step = the group's index (a resumed sweep
        # skips the groups it already holds, so rows are never duplicated)
        ok = sum(r.status == OK for r in result.results)
        with HistoryWriter(layout.SweepFolder(self.out).history, HISTORY_COLUMNS) as history:
            history.append(
                group.index,
                runs=len(result.results),
                ok=ok,
                failed=len(result.results) - ok,
                compile_s=float(result.compile_s or 0.0),
                run_s=float(result.run_s or 0.0),
            )


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclasses.dataclass
class SweepPlan:
    """A sweep ready to run: its spec (what ``sweep_spec.json`` records), how to run it into a
    store, whether its data are synthetic, and the figure's title."""

    kind: str
    spec: dict
    run: Callable[[SweepStore], SweepResult]
    synthetic: bool
    title: str


def plan_udf_sweep(
    grid: dict,
    seeds: int,
    *,
    seed: int = 0,
    cloud=None,
    preset: str = "quick",
    held_out_queries: int = 20_000,
    progress: bool = True,
    sweep_fn=None,
) -> SweepPlan:
    """A udf sweep of ``cloud`` (a file; default the embedded default cloud) from ``preset``."""
    cloud_path = Path(cloud) if cloud is not None else default_cloud_path()
    base = UDFConfig.preset(preset)
    pc = load_cloud(cloud_path)
    held_out = HeldOut.for_config(base, n_queries=held_out_queries)
    synthetic = cloud_path.resolve() == default_cloud_path().resolve()
    data = {
        "cloud": str(cloud_path) if cloud is not None else "embedded default cloud",
        "cloud_sha256": _file_sha256(cloud_path),
        "synthetic": synthetic,
    }
    spec = {
        "kind": "udf",
        "grid": grid,
        "seeds": seed_list(seeds, seed),
        "preset": preset,
        "base": base.to_dict(),
        "held_out": dataclasses.asdict(held_out),
        "data": data,
    }

    def run(store: SweepStore) -> SweepResult:
        result = udf_sweep(
            pc,
            grid,
            seeds,
            base=base,
            base_seed=seed,
            held_out=held_out,
            progress=progress,
            store=store,
            sweep_fn=sweep_fn,
        )
        result.meta.update(data=data, preset=preset)
        return result

    title = f"UDF sweep on {cloud_path.name if cloud is not None else 'the embedded default cloud'}"
    return SweepPlan("udf", spec, run, synthetic, title)


def plan_policy_sweep(
    grid: dict,
    seeds: int,
    *,
    seed: int = 0,
    udf_dir=None,
    scene: str | None = None,
    goal=None,
    starts: int = 32,
    min_start_clearance: float = 0.05,
    progress: bool = True,
    sweep_fn=None,
    guidance: str = "none",
    guidance_config: GuidanceConfig | None = None,
) -> SweepPlan:
    """A policy sweep on a ``vger fit`` folder ``udf_dir`` or a synthetic ``scene``'s exact
    geometry; guidance: the base DS, "none" (the paper's attractor) or "geodesic"."""
    if (udf_dir is None) == (scene is None):
        raise ValueError(
            "a policy sweep needs exactly one of udf_dir (a `vger fit` folder) or scene (a synthetic scene name)"
        )
    if udf_dir is not None:
        problem = udf_problem(udf_dir, goal=goal, n_starts=starts, min_start_clearance=min_start_clearance)
        identity = {"udf_dir": str(udf_dir), "udf_json_sha256": _file_sha256(layout.FitFolder(udf_dir).udf_meta)}
    else:
        problem = scene_problem(scene, goal=goal, n_starts=starts, min_start_clearance=min_start_clearance)  # pyright: ignore[reportArgumentType]  (exactly one of udf_dir or scene, checked above)
        identity = {"scene": scene}
    data = {**identity, **problem.describe()}
    guidance_config = guidance_config or GuidanceConfig()
    spec = {
        "kind": "policy",
        "grid": grid,
        "seeds": seed_list(seeds, seed),
        "data": data,
        "guidance": guidance,
        **({"guidance_config": guidance_config.to_dict()} if guidance == "geodesic" else {}),
    }

    def run(store: SweepStore) -> SweepResult:
        result = policy_sweep(
            problem,
            grid,
            seeds,
            base_seed=seed,
            progress=progress,
            store=store,
            sweep_fn=sweep_fn,
            guidance=guidance,
            guidance_config=guidance_config,
        )
        result.meta["data"] = data
        return result

    return SweepPlan("policy", spec, run, problem.synthetic, f"policy sweep on {problem.source}")


def render_sweep_figure(result: SweepResult, title: str, synthetic: bool):
    """The sweep's figure (heatmaps for a 2-D grid, lines otherwise) of ``FIGURE_METRICS``."""
    return sweep_figure(result, FIGURE_METRICS[result.kind], title=title + (" (synthetic)" if synthetic else ""))


def sweep_report(result: SweepResult, *, synthetic: bool, resumed_groups: int, wall_s: float) -> dict:
    """The ``sweep.json`` record: the result's table and summary, and where and how it ran."""
    report = result.to_json()
    report.update(
        {
            "synthetic": synthetic,
            **({"note": SYNTHETIC_NOTE} if synthetic else {}),
            "resumed_groups": resumed_groups,
            "wall_s": wall_s,
            "device": str(jax.devices()[0]),
            "host": platform.node(),
            "files": list(layout.SweepFolder.FILES),
        }
    )
    return report


def write_sweep_folder(out, result: SweepResult, figure, report: Mapping) -> Path:
    """Writes the table, the figure and ``sweep.json`` (last: it marks a finished sweep) into ``out``."""
    folder = layout.SweepFolder(out)
    png = figure_png(figure, dpi=FIGURE_DPI)
    atomic_write_text(folder.csv, result.to_csv())
    atomic_write_bytes(folder.figure, png)
    atomic_write_json(folder.json, report)
    return folder.root


def sweep_command(
    kind: str,
    grid: Mapping[str, Sequence[Any]] | Sequence[str],
    seeds: int,
    out,
    *,
    seed: int = 0,
    steps: int | None = None,
    cloud=None,
    preset: str = "quick",
    udf_dir=None,
    scene: str | None = None,
    goal=None,
    starts: int = 32,
    min_start_clearance: float = 0.05,
    held_out_queries: int = 20_000,
    guidance: str = "none",
    guidance_config: GuidanceConfig | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    sweep_fn=None,
    mesh=None,
) -> dict:
    """Runs a sweep into ``out`` (see the module docstring) and returns the ``sweep.json`` dict.

    kind: "udf" (fit a UDF to ``cloud``, default the embedded default cloud, from the
    ``preset`` base) or "policy" (roll the policy out on a ``vger fit`` folder ``udf_dir``
    towards ``goal``, or on the synthetic ``scene``'s exact geometry, default goals: its
    tasks'); grid: {name: values} or ``name=v1,v2`` strings; a one-value entry simply sets
    that setting; seeds: N seeds from ``seed``; steps: shorthand for a one-value ``steps``
    entry (training steps of a udf sweep, rollout steps of a policy sweep); starts,
    min_start_clearance: random starts per seed (policy); held_out_queries: held-out queries
    of each kind (udf); guidance, guidance_config: the policy's base DS, "none" (the paper's
    attractor) or "geodesic" (``vger_jax.sweep.policy.SweepGuidance``), recorded in
    ``sweep_spec.json`` and ``sweep.json``; mesh: a ``jax.sharding.Mesh`` to shard each group's configurations over
    (``mesh_sweep_fn``); sweep_fn: a replacement for the vmapped group function.
    A folder another process is writing is refused at once (``RunFolderBusy``).
    """
    t0 = time.perf_counter()
    if kind not in KINDS:
        raise SweepGridError(f"unknown sweep kind {kind!r}; choose one of {', '.join(KINDS)}")
    if mesh is not None and sweep_fn is None:
        sweep_fn = mesh_sweep_fn(kind, mesh)
    grid = as_grid(kind, grid)
    if steps is not None:
        if "steps" in grid:
            raise SweepGridError("steps is given twice (steps and a grid entry steps=...); give it once")
        grid = {**grid, **as_grid(kind, {"steps": [steps]})}
    if kind == "udf":
        if udf_dir is not None or scene is not None or goal is not None:
            raise ValueError("udf_dir, scene and goal belong to a policy sweep; a udf sweep takes cloud")
        if guidance != "none":
            raise ValueError("guidance belongs to a policy sweep; a udf sweep fits fields")
        plan = plan_udf_sweep(
            grid,
            seeds,
            seed=seed,
            cloud=cloud,
            preset=preset,
            held_out_queries=held_out_queries,
            progress=progress,
            sweep_fn=sweep_fn,
        )
    else:
        if cloud is not None:
            raise ValueError("cloud belongs to a udf sweep; a policy sweep takes udf_dir or scene")
        plan = plan_policy_sweep(
            grid,
            seeds,
            seed=seed,
            udf_dir=udf_dir,
            scene=scene,
            goal=goal,
            starts=starts,
            min_start_clearance=min_start_clearance,
            progress=progress,
            sweep_fn=sweep_fn,
            guidance=guidance,
            guidance_config=guidance_config,
        )
    with run_folder_lock(out):
        store = SweepStore(out, plan.spec, retry_failed=retry_failed)
        store.open()
        result = plan.run(store)
        figure = render_sweep_figure(result, plan.title, plan.synthetic)
        report = sweep_report(
            result, synthetic=plan.synthetic, resumed_groups=store.resumed_groups, wall_s=time.perf_counter() - t0
        )
        write_sweep_folder(out, result, figure, report)
    return report


def summarize_sweep(report: Mapping, out) -> str:
    """A few lines for the terminal: size, compiles, failures, the best grid point."""
    kind = report["kind"]
    grid = ", ".join(f"{k}={','.join(map(str, v))}" for k, v in report["grid"].items()) or "(no grid)"
    compiles = report["n_groups"] - report.get("resumed_groups", 0)
    lines = [
        f"{kind} sweep: {out}",
        f"  grid {grid}; seeds {report['seeds']}",
        f"  {report['n_runs']} runs in {report['n_groups']} group(s) "
        f"({compiles} compiled now, {report.get('resumed_groups', 0)} resumed); {report['n_failed']} failed; "
        f"{report['wall_s']:.1f} s on {report['device']}",
    ]
    metric, sense = report["primary_metric"]["name"], report["primary_metric"]["best"]
    best = report.get("best")
    if best is not None:
        varying = [k for k, v in report["grid"].items() if len(v) > 1]
        values = ", ".join(f"{k}={best[k]}" for k in varying) or "the only grid point"
        lines.append(
            f"  best ({sense} {metric}): {values}: {best[f'{metric}_mean']:.4g}"
            + (f" ± {best[f'{metric}_std']:.2g} over {best['n_ok']} seeds" if best["n_ok"] > 1 else "")
        )
    else:
        lines.append("  every run failed")
    failures = sorted({r["reason"] for r in report["runs"] if r["status"] != "ok"})
    for reason in failures[:5]:
        lines.append(f"  failed: {reason}")
    lines.append(f"  files: {' '.join(report['files'])}")
    if report.get("synthetic"):
        lines.append("  (" + SYNTHETIC_NOTE + ")")
    return "\n".join(lines)


__all__ = [
    "FIGURE_METRICS",
    "SYNTHETIC_NOTE",
    "SweepMismatchError",
    "SweepPlan",
    "SweepStore",
    "mesh_sweep_fn",
    "plan_policy_sweep",
    "plan_udf_sweep",
    "policy_sweep",
    "render_sweep_figure",
    "summarize_sweep",
    "sweep_command",
    "sweep_report",
    "udf_sweep",
    "write_sweep_folder",
]
