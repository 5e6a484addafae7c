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
from pathlib import Path
from typing import Any, Mapping, Sequence

from vger_jax import layout
from vger_jax.storage import atomic_write_bytes, atomic_write_json, atomic_write_text
from vger_jax.sweep.engine import Group, GroupResult, plan_groups, run_groups
from vger_jax.sweep.grid import SweepGridError, SweepSpace, expand_runs, parse_grid, seed_list, validate_grid
from vger_jax.sweep.table import SweepResult, figure_png, sweep_figure

SPEC_FILE = layout.SWEEP_SPEC_FILE
GROUPS_DIR = layout.SWEEP_GROUPS_DIR
CSV_FILE = layout.SWEEP_CSV_FILE
JSON_FILE = layout.SWEEP_JSON_FILE
FIGURE_FILE = layout.SWEEP_FIGURE_FILE
FORMAT_VERSION = 1
KINDS = ("udf", "policy")

SYNTHETIC_NOTE = ("synthetic: the data are the embedded default cloud or a synthetic scene (analytic primitives), "
                  "not a reconstruction by a real model")
# Metrics shown in the figure, per kind.
FIGURE_METRICS = {"udf": ("field_mae", "field_mae_box", "final_loss"),
                  "policy": ("success_rate", "collision_rate", "min_clearance", "mean_path_ratio")}


class SweepMismatchError(ValueError):
    """An output folder that holds a different sweep (or files that are not a sweep)."""


def _space(kind: str) -> SweepSpace:
    if kind == "udf":
        from vger_jax.sweep.udf import UDF_SPACE

        return UDF_SPACE
    if kind == "policy":
        from vger_jax.sweep.policy import POLICY_SPACE

        return POLICY_SPACE
    raise SweepGridError(f"unknown sweep kind {kind!r}; choose one of {', '.join(KINDS)}")


def as_grid(kind: str, grid: Mapping[str, Sequence[Any]] | Sequence[str] | None) -> dict[str, list]:
    """A typed, validated grid from a dict {name: values} or ``name=v1,v2`` strings."""
    space = _space(kind)
    if grid is None:
        return {}
    if isinstance(grid, Mapping):
        return validate_grid(grid, space)
    return parse_grid(list(grid), space)


# ---------------------------------------------------------------------------- in-memory sweeps


def udf_sweep(cloud, grid, seeds: int = 1, *, base=None, base_seed: int = 0, held_out=None, progress: bool = True,
              store: "SweepStore | None" = None, sweep_fn=None) -> SweepResult:
    """Fits a UDF to ``cloud`` (a ``PointCloud``) for every grid point × seed.

    grid: {name: values} or ``name=v1,v2`` strings (``vger_jax.sweep.udf.UDF_SPACE`` lists the
    names); base: the ``UDFConfig`` the grid modifies (default ``UDFConfig.quick()``); seeds
    ``base_seed`` .. ``base_seed + seeds - 1``; held_out: a ``HeldOut`` (default: 20 000 of
    each kind, the base's σ range). One ``jit(vmap(train))`` per shape-sharing group.
    """
    from vger_jax.sweep import udf as udf_sweeps
    from vger_jax.udf.config import UDFConfig

    base = base or UDFConfig.quick()
    grid = as_grid("udf", grid)
    held_out = held_out or udf_sweeps.HeldOut.for_config(base)
    runs = expand_runs(grid, seed_list(seeds, base_seed))
    groups = plan_groups(runs, udf_sweeps.UDF_SPACE, lambda run: udf_sweeps.udf_config_for(base, run))
    results = _run(groups, lambda g: udf_sweeps.run_udf_group(g, cloud, held_out, sweep_fn=sweep_fn),
                   udf_sweeps.UDF_METRICS, store, progress, "sweep udf")
    meta = {"base": base.to_dict(), "held_out": dataclasses.asdict(held_out),
            "data": {"source": getattr(cloud, "source", None) or "in-memory cloud", "points": len(cloud)}}
    return SweepResult("udf", grid, seed_list(seeds, base_seed), runs, results, udf_sweeps.UDF_METRICS,
                       udf_sweeps.PRIMARY_METRIC, meta)


def policy_sweep(problem, grid, seeds: int = 1, *, base_policy=None, base_rollout=None, base_seed: int = 0,
                 progress: bool = True, store: "SweepStore | None" = None, sweep_fn=None) -> SweepResult:
    """Rolls the metric policy out on ``problem`` (a ``PolicyProblem``) for every grid point ×
    seed (each seed draws its own starts).

    grid: {name: values} or ``name=v1,v2`` strings (``vger_jax.sweep.policy.POLICY_SPACE``);
    base_policy: ``PolicyConfig`` (paper values by default); base_rollout: ``RolloutSettings``.
    One ``jit(vmap(...))`` per (steps, integrator).
    """
    from vger_jax.policy.metric import PolicyConfig
    from vger_jax.sweep import policy as policy_sweeps

    base_policy = base_policy or PolicyConfig()
    base_rollout = base_rollout or policy_sweeps.RolloutSettings()
    grid = as_grid("policy", grid)
    runs = expand_runs(grid, seed_list(seeds, base_seed))
    groups = plan_groups(runs, policy_sweeps.POLICY_SPACE,
                         lambda run: policy_sweeps.policy_config_for(base_policy, base_rollout, run))
    results = _run(groups, lambda g: policy_sweeps.run_policy_group(g, problem, sweep_fn=sweep_fn),
                   policy_sweeps.POLICY_METRICS, store, progress, "sweep policy")
    meta = {"base": {"policy": dataclasses.asdict(base_policy), "rollout": dataclasses.asdict(base_rollout)},
            "data": problem.describe()}
    return SweepResult("policy", grid, seed_list(seeds, base_seed), runs, results, policy_sweeps.POLICY_METRICS,
                       policy_sweeps.PRIMARY_METRIC, meta)


def _run(groups: list[Group], run_group, metric_names, store, progress: bool, desc: str) -> list[GroupResult]:
    return run_groups(groups, run_group, metric_names=metric_names, progress=progress, desc=desc,
                      finished=store.finished if store is not None else None,
                      on_done=store.save if store is not None else None)


# ---------------------------------------------------------------------------- the folder


def _canonical(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, numpy scalars Python ones)."""
    from vger_jax.storage import to_json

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
                    f"{out} holds a different sweep ({diff}); choose another --out folder or delete this one")
            return
        if out.is_dir() and any(out.iterdir()):
            raise FileExistsError(f"{out} already holds files that are not a `vger sweep`; "
                                  "choose an empty or new --out folder")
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


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def mesh_sweep_fn(kind: str, mesh):
    """The ``sweep_fn`` that shards a group's configuration axis over ``mesh``'s devices
    (``vger_jax.parallel.batch_map``; a batch the device count does not divide is padded).
    A mesh of one gives the same numbers as the default vmapped call."""
    import jax

    from vger_jax.parallel import batch_map

    if kind == "udf":
        from vger_jax.sweep.udf import make_udf_train

        def sharded_udf(template, *, eval_batch):
            fn = jax.vmap(make_udf_train(template, eval_batch=eval_batch))
            return lambda inputs: batch_map(fn, inputs, mesh=mesh)

        return sharded_udf
    if kind == "policy":
        from vger_jax.sweep.policy import make_policy_evaluation

        def sharded_policy(steps, integrator):
            fn = jax.vmap(make_policy_evaluation(steps, integrator), in_axes=(None, 0))
            return lambda field, inputs: batch_map(fn, field, inputs, mesh=mesh, in_axes=(None, 0))

        return sharded_policy
    raise ValueError(f"sweep kind must be udf or policy, got {kind!r}")


def sweep_command(kind: str, grid: Mapping[str, Sequence[Any]] | Sequence[str], seeds: int, out, *, seed: int = 0,
                  steps: int | None = None, cloud=None, preset: str = "quick", udf_dir=None, scene: str | None = None,
                  goal=None,
                  starts: int = 32, min_start_clearance: float = 0.05, held_out_queries: int = 20_000,
                  retry_failed: bool = False, progress: bool = True, sweep_fn=None, mesh=None) -> dict:
    """Runs a sweep into ``out`` (see the module docstring) and returns the ``sweep.json`` dict.

    kind: "udf" (fit a UDF to ``cloud``, default the embedded default cloud, from the
    ``preset`` base) or "policy" (roll the policy out on a ``vger fit`` folder ``udf_dir``
    towards ``goal``, or on the synthetic ``scene``'s exact geometry, default goals: its
    tasks'); grid: {name: values} or ``name=v1,v2`` strings; a one-value entry simply sets
    that setting; seeds: N seeds from ``seed``; steps: shorthand for a one-value ``steps``
    entry (training steps of a udf sweep, rollout steps of a policy sweep); starts,
    min_start_clearance: random starts per seed (policy); held_out_queries: held-out queries
    of each kind (udf); mesh: a ``jax.sharding.Mesh`` to shard each group's configurations over
    (``mesh_sweep_fn``); sweep_fn: a replacement for the vmapped group function.
    """
    t0 = time.perf_counter()
    if mesh is not None and sweep_fn is None:
        sweep_fn = mesh_sweep_fn(kind, mesh)
    out = Path(out)
    grid = as_grid(kind, grid)
    if steps is not None:
        if "steps" in grid:
            raise SweepGridError("steps is given twice (steps and a grid entry steps=...); give it once")
        grid = {**grid, **as_grid(kind, {"steps": [steps]})}
    seeds_used = seed_list(seeds, seed)
    if kind == "udf":
        from vger_jax.cloud import default_cloud_path, load_cloud
        from vger_jax.sweep.udf import HeldOut
        from vger_jax.udf.config import UDFConfig

        if udf_dir is not None or scene is not None or goal is not None:
            raise ValueError("udf_dir, scene and goal belong to a policy sweep; a udf sweep takes cloud")
        cloud_path = Path(cloud) if cloud is not None else default_cloud_path()
        base = UDFConfig.preset(preset)
        pc = load_cloud(cloud_path)
        held_out = HeldOut.for_config(base, n_queries=held_out_queries)
        synthetic = cloud_path.resolve() == default_cloud_path().resolve()
        data = {"cloud": str(cloud_path) if cloud is not None else "embedded default cloud",
                "cloud_sha256": _file_sha256(cloud_path), "synthetic": synthetic}
        spec = {"kind": kind, "grid": grid, "seeds": seeds_used, "preset": preset, "base": base.to_dict(),
                "held_out": dataclasses.asdict(held_out), "data": data}
        store = SweepStore(out, spec, retry_failed=retry_failed)
        store.open()
        result = udf_sweep(pc, grid, seeds, base=base, base_seed=seed, held_out=held_out, progress=progress,
                           store=store, sweep_fn=sweep_fn)
        result.meta["data"] = data
        result.meta["preset"] = preset
        title = f"UDF sweep on {cloud_path.name if cloud is not None else 'the embedded default cloud'}"
    elif kind == "policy":
        from vger_jax.sweep.policy import scene_problem, udf_problem

        if cloud is not None:
            raise ValueError("cloud belongs to a udf sweep; a policy sweep takes udf_dir or scene")
        if (udf_dir is None) == (scene is None):
            raise ValueError("a policy sweep needs exactly one of udf_dir (a `vger fit` folder) or scene "
                             "(a synthetic scene name)")
        if udf_dir is not None:
            problem = udf_problem(udf_dir, goal=goal, n_starts=starts, min_start_clearance=min_start_clearance)
            meta_path = layout.FitFolder(udf_dir).udf_meta
            identity = {"udf_dir": str(udf_dir), "udf_json_sha256": _file_sha256(meta_path)}
        else:
            problem = scene_problem(scene, goal=goal, n_starts=starts, min_start_clearance=min_start_clearance)
            identity = {"scene": scene}
        data = {**identity, **problem.describe()}
        spec = {"kind": kind, "grid": grid, "seeds": seeds_used, "data": data}
        store = SweepStore(out, spec, retry_failed=retry_failed)
        store.open()
        result = policy_sweep(problem, grid, seeds, base_seed=seed, progress=progress, store=store, sweep_fn=sweep_fn)
        result.meta["data"] = data
        synthetic = problem.synthetic
        title = f"policy sweep on {problem.source}"
    else:
        raise SweepGridError(f"unknown sweep kind {kind!r}; choose one of {', '.join(KINDS)}")

    import jax

    title += " (synthetic)" if synthetic else ""
    fig = sweep_figure(result, FIGURE_METRICS[kind], title=title)
    png = figure_png(fig)
    report = result.to_json()
    report.update({"synthetic": synthetic, **({"note": SYNTHETIC_NOTE} if synthetic else {}),
                   "resumed_groups": store.resumed_groups, "wall_s": time.perf_counter() - t0,
                   "device": str(jax.devices()[0]), "host": platform.node(),
                   "files": list(layout.SweepFolder.FILES)})
    atomic_write_text(out / CSV_FILE, result.to_csv())
    atomic_write_bytes(out / FIGURE_FILE, png)
    atomic_write_json(out / JSON_FILE, report)  # last: its presence marks a finished sweep
    return report


def summarize_sweep(report: Mapping, out) -> str:
    """A few lines for the terminal: size, compiles, failures, the best grid point."""
    kind = report["kind"]
    grid = ", ".join(f"{k}={','.join(map(str, v))}" for k, v in report["grid"].items()) or "(no grid)"
    compiles = report["n_groups"] - report.get("resumed_groups", 0)
    lines = [f"{kind} sweep: {out}",
             f"  grid {grid}; seeds {report['seeds']}",
             f"  {report['n_runs']} runs in {report['n_groups']} group(s) "
             f"({compiles} compiled now, {report.get('resumed_groups', 0)} resumed); {report['n_failed']} failed; "
             f"{report['wall_s']:.1f} s on {report['device']}"]
    metric, sense = report["primary_metric"]["name"], report["primary_metric"]["best"]
    best = report.get("best")
    if best is not None:
        varying = [k for k, v in report["grid"].items() if len(v) > 1]
        values = ", ".join(f"{k}={best[k]}" for k in varying) or "the only grid point"
        lines.append(f"  best ({sense} {metric}): {values}: {best[f'{metric}_mean']:.4g}"
                     + (f" ± {best[f'{metric}_std']:.2g} over {best['n_ok']} seeds" if best["n_ok"] > 1 else ""))
    else:
        lines.append("  every run failed")
    failures = sorted({r["reason"] for r in report["runs"] if r["status"] != "ok"})
    for reason in failures[:5]:
        lines.append(f"  failed: {reason}")
    lines.append(f"  files: {' '.join(report['files'])}")
    if report.get("synthetic"):
        lines.append("  (" + SYNTHETIC_NOTE + ")")
    return "\n".join(lines)
