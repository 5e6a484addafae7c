"""Sweeps in memory: every grid point × seed, one ``jit(vmap(...))`` per shape-sharing group.

``udf_sweep(cloud, grid, seeds)`` and ``policy_sweep(problem, grid, seeds)`` return a
``SweepResult``; nothing here writes files. A ``store`` (any object with ``finished(group)``
and ``save(group, result)``, e.g. ``vger_jax.commands.sweep.SweepStore``) lets a caller skip
finished groups and keep each group's result as soon as it is done.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import jax

from vger_jax.parallel import batch_map
from vger_jax.policy.guidance import GuidanceConfig
from vger_jax.policy.metric import PolicyConfig
from vger_jax.sweep import policy as policy_sweeps
from vger_jax.sweep import udf as udf_sweeps
from vger_jax.sweep.engine import Group, GroupResult, plan_groups, run_groups
from vger_jax.sweep.grid import SweepGridError, SweepSpace, expand_runs, parse_grid, seed_list, validate_grid
from vger_jax.sweep.table import SweepResult
from vger_jax.udf.config import UDFConfig

KINDS = ("udf", "policy")


class GroupStore(Protocol):
    """Where finished groups are kept (``vger_jax.commands.sweep.SweepStore`` keeps them in files)."""

    def finished(self, group: Group) -> GroupResult | None: ...

    def save(self, group: Group, result: GroupResult) -> None: ...


def _space(kind: str) -> SweepSpace:
    if kind == "udf":
        return udf_sweeps.UDF_SPACE
    if kind == "policy":
        return policy_sweeps.POLICY_SPACE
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


def udf_sweep(
    cloud,
    grid,
    seeds: int = 1,
    *,
    base=None,
    base_seed: int = 0,
    held_out=None,
    progress: bool = True,
    store: GroupStore | None = None,
    sweep_fn=None,
) -> SweepResult:
    """Fits a UDF to ``cloud`` (a ``PointCloud``) for every grid point × seed.

    grid: {name: values} or ``name=v1,v2`` strings (``vger_jax.sweep.udf.UDF_SPACE`` lists the
    names); base: the ``UDFConfig`` the grid modifies (default ``UDFConfig.quick()``); seeds
    ``base_seed`` .. ``base_seed + seeds - 1``; held_out: a ``HeldOut`` (default: 20 000 of
    each kind, the base's σ range). One ``jit(vmap(train))`` per shape-sharing group.
    """
    base = base or UDFConfig.quick()
    grid = as_grid("udf", grid)
    held_out = held_out or udf_sweeps.HeldOut.for_config(base)
    runs = expand_runs(grid, seed_list(seeds, base_seed))
    groups = plan_groups(runs, udf_sweeps.UDF_SPACE, lambda run: udf_sweeps.udf_config_for(base, run))
    results = _run(
        groups,
        lambda g, progress_fn=None: udf_sweeps.run_udf_group(
            g, cloud, held_out, sweep_fn=sweep_fn, progress_fn=progress_fn
        ),
        udf_sweeps.UDF_METRICS,
        store,
        progress,
        "sweep udf",
    )
    meta = {
        "base": base.to_dict(),
        "held_out": dataclasses.asdict(held_out),
        "data": {"source": getattr(cloud, "source", None) or "in-memory cloud", "points": len(cloud)},
    }
    return SweepResult(
        "udf", grid, seed_list(seeds, base_seed), runs, results, udf_sweeps.UDF_METRICS, udf_sweeps.PRIMARY_METRIC, meta
    )


def policy_sweep(
    problem,
    grid,
    seeds: int = 1,
    *,
    base_policy=None,
    base_rollout=None,
    base_seed: int = 0,
    progress: bool = True,
    store: GroupStore | None = None,
    sweep_fn=None,
    guidance: str = "none",
    guidance_config: GuidanceConfig | None = None,
) -> SweepResult:
    """Rolls the metric policy out on ``problem`` (a ``PolicyProblem``) for every grid point ×
    seed (each seed draws its own starts).

    grid: {name: values} or ``name=v1,v2`` strings (``vger_jax.sweep.policy.POLICY_SPACE``);
    base_policy: ``PolicyConfig`` (paper values by default); base_rollout: ``RolloutSettings``.
    guidance: the base DS, "none" (the paper's attractor) or "geodesic" (``GeodesicGuidance``,
    settings ``guidance_config``; one grid per sweep, one map per (r, goal)).
    One ``jit(vmap(...))`` per (steps, integrator).
    """
    base_policy = base_policy or PolicyConfig()
    base_rollout = base_rollout or policy_sweeps.RolloutSettings()
    if guidance not in policy_sweeps.GUIDANCE_CHOICES:
        raise ValueError(f"guidance must be one of {policy_sweeps.GUIDANCE_CHOICES}, got {guidance!r}")
    guide = (
        policy_sweeps.SweepGuidance.for_problem(problem, guidance_config, policy_config=base_policy)
        if guidance == "geodesic"
        else None
    )
    grid = as_grid("policy", grid)
    runs = expand_runs(grid, seed_list(seeds, base_seed))
    groups = plan_groups(
        runs, policy_sweeps.POLICY_SPACE, lambda run: policy_sweeps.policy_config_for(base_policy, base_rollout, run)
    )
    results = _run(
        groups,
        lambda g, progress_fn=None: policy_sweeps.run_policy_group(
            g, problem, sweep_fn=sweep_fn, progress_fn=progress_fn, guidance=guide
        ),
        policy_sweeps.POLICY_METRICS,
        store,
        progress,
        "sweep policy",
    )
    meta = {
        "base": {"policy": dataclasses.asdict(base_policy), "rollout": dataclasses.asdict(base_rollout)},
        "data": problem.describe(),
        "frame_scale": policy_sweeps.problem_frame_scale(problem, base_policy),
        "guidance": guidance,
        **({"guidance_info": {**guide.describe(), "maps_built": len(guide.maps)}} if guide is not None else {}),
    }
    return SweepResult(
        "policy",
        grid,
        seed_list(seeds, base_seed),
        runs,
        results,
        policy_sweeps.POLICY_METRICS,
        policy_sweeps.PRIMARY_METRIC,
        meta,
    )


def _run(groups: list[Group], run_group, metric_names, store, progress: bool, desc: str) -> list[GroupResult]:
    # With progress, a second bar moves within each group, from inside its compiled loop.
    return run_groups(
        groups,
        run_group,
        metric_names=metric_names,
        progress=progress,
        desc=desc,
        step_progress=progress,
        finished=store.finished if store is not None else None,
        on_done=store.save if store is not None else None,
    )


def mesh_sweep_fn(kind: str, mesh):
    """The ``sweep_fn`` that shards a group's configuration axis over ``mesh``'s devices
    (``vger_jax.parallel.batch_map``; a batch the device count does not divide is padded).
    A mesh of one gives the same numbers as the default vmapped call."""
    if kind == "udf":

        def sharded_udf(template, *, eval_batch, progress_fn=None):
            fn = jax.vmap(udf_sweeps.make_udf_train(template, eval_batch=eval_batch, progress_fn=progress_fn))
            return lambda inputs: batch_map(fn, inputs, mesh=mesh)

        return sharded_udf
    if kind == "policy":

        def sharded_policy(steps, integrator, progress_fn=None):
            fn = jax.vmap(
                policy_sweeps.make_policy_evaluation(steps, integrator, progress_fn=progress_fn), in_axes=(None, 0)
            )
            return lambda field, inputs: batch_map(fn, field, inputs, mesh=mesh, in_axes=(None, 0))

        return sharded_policy
    raise ValueError(f"sweep kind must be udf or policy, got {kind!r}")


__all__ = ["GroupStore", "KINDS", "as_grid", "mesh_sweep_fn", "policy_sweep", "udf_sweep"]
