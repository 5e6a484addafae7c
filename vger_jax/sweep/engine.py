"""Running a sweep's groups: one compiled, vmapped call per group, failures recorded per run.

A *group* is the set of runs that share every shape-changing setting; the kind's
``run_group`` evaluates all of its valid runs in one ``jit(vmap(...))`` call. An exception in
a group (an out-of-memory error, say) marks that group's runs failed and the sweep goes on;
``KeyboardInterrupt`` stops it (finished groups are kept by the caller's ``on_done``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from vger_jax.progress import ProgressFn
from vger_jax.sweep.grid import Run, SweepSpace, group_runs

OK = "ok"
FAILED = "failed"


@dataclasses.dataclass
class Group:
    """Runs that share shapes. key: {static setting: value} (JSON-able) naming the group;
    configs: the full configuration of each run (None where it is invalid); errors: the
    validation error of each run (None where it is valid)."""

    index: int
    key: dict
    runs: list[Run]
    configs: list[Any]
    errors: list[str | None]

    @property
    def valid(self) -> list[int]:
        """Positions (in ``runs``) of the runs that can be evaluated."""
        return [i for i, e in enumerate(self.errors) if e is None]

    def describe(self) -> str:
        key = ", ".join(f"{k}={v}" for k, v in self.key.items())
        return f"group {self.index} ({key or 'all shapes shared'}; {len(self.runs)} run{'s' * (len(self.runs) != 1)})"


@dataclasses.dataclass
class RunResult:
    """status: "ok" or "failed"; reason: why it failed ("" when ok); metrics: {name: float
    or None}."""

    status: str
    reason: str
    metrics: dict

    def to_dict(self) -> dict:
        return {"status": self.status, "reason": self.reason, "metrics": self.metrics}

    @classmethod
    def from_dict(cls, d: Mapping) -> RunResult:
        return cls(status=d["status"], reason=d["reason"], metrics=dict(d["metrics"]))


@dataclasses.dataclass
class GroupResult:
    """The results of one group, in the order of ``Group.runs``, and its timings (s)."""

    index: int
    key: dict
    run_indices: list[int]
    results: list[RunResult]
    compile_s: float | None = None
    run_s: float | None = None
    error: str | None = None  # set when the whole group raised
    info: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "key": self.key,
            "run_indices": self.run_indices,
            "results": [r.to_dict() for r in self.results],
            "compile_s": self.compile_s,
            "run_s": self.run_s,
            "error": self.error,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> GroupResult:
        return cls(
            index=d["index"],
            key=dict(d["key"]),
            run_indices=list(d["run_indices"]),
            results=[RunResult.from_dict(r) for r in d["results"]],
            compile_s=d.get("compile_s"),
            run_s=d.get("run_s"),
            error=d.get("error"),
            info=dict(d.get("info") or {}),
        )


def plan_groups(runs: Sequence[Run], space: SweepSpace, make_config: Callable[[Run], Any]) -> list[Group]:
    """The full configuration of every run (``make_config(run)``; a ValueError from it makes
    the run invalid, with the message as its reason), grouped by the run's values of the
    static (shape-changing) settings: every other setting is either array-valued or the
    base's, so a group shares one compiled program."""
    configs, errors = {}, {}
    for run in runs:
        try:
            configs[run.index], errors[run.index] = make_config(run), None
        except ValueError as err:
            configs[run.index], errors[run.index] = None, f"invalid configuration: {err}"

    def key_of(run: Run):
        return tuple((k, v) for k, v in run.values.items() if k in space.static_names)

    return [
        Group(
            index=i,
            key=dict(key),
            runs=members,
            configs=[configs[r.index] for r in members],
            errors=[errors[r.index] for r in members],
        )
        for i, (key, members) in enumerate(group_runs(runs, key_of))
    ]


def failed_group(group: Group, reason: str, metric_names: Sequence[str]) -> GroupResult:
    """Every run of ``group`` failed (its own validation error where it has one, else ``reason``)."""
    empty = {m: None for m in metric_names}
    results = [RunResult(FAILED, e if e is not None else reason, dict(empty)) for e in group.errors]
    return GroupResult(group.index, group.key, [r.index for r in group.runs], results, error=reason)


def run_groups(
    groups: Sequence[Group],
    run_group: Callable[..., GroupResult],
    *,
    metric_names: Sequence[str],
    finished: Callable[[Group], GroupResult | None] | None = None,
    on_done: Callable[[Group, GroupResult], None] | None = None,
    progress: bool = True,
    desc: str = "sweep",
    progress_fn: ProgressFn | None = None,
    step_progress: bool = False,
    step_progress_fn: Callable[[Group], ProgressFn | None] | None = None,
) -> list[GroupResult]:
    """Evaluates each group with ``run_group`` (skipping those ``finished`` returns a result for).

    An ``Exception`` from ``run_group`` fails that group's runs with the error as the reason;
    ``on_done(group, result)`` is called after each newly evaluated group (to store it).

    Progress: ``progress_fn(groups done, groups)`` after each group and
    ``progress_fn.set_description(text)`` where it has one; with ``progress`` and no
    progress_fn, a ``vger_jax.progress.ProgressBar`` (quiet off a terminal). With
    ``step_progress``, ``run_group(group, progress_fn=...)`` is called with the group's step
    progress, reported from inside its compiled loop: ``step_progress_fn(group)``, or a second
    bar (``progress`` only) that starts over for every group.
    """
    from vger_jax.progress import ProgressBar, progress_bar

    owned = []
    if progress_fn is None and progress:
        progress_fn = ProgressBar(desc, unit="group")
        owned.append(progress_fn)
    # None where it would draw nothing: the groups' compiled loops then have no callback.
    steps_bar = None
    if step_progress and step_progress_fn is None:
        steps_bar = progress_bar(f"{desc}: steps", enabled=progress, leave=False)
    if steps_bar is not None:
        owned.append(steps_bar)

        def steps_bar_for(group: Group, steps_bar: ProgressBar = steps_bar) -> ProgressFn:
            steps_bar.reset()
            steps_bar.set_description(f"{desc}: group {group.index} steps")
            return steps_bar

        step_progress_fn = steps_bar_for

    def describe(text: str) -> None:
        if hasattr(progress_fn, "set_description"):
            progress_fn.set_description(f"{desc} ({text})")  # pyright: ignore[reportOptionalMemberAccess]  (hasattr ruled out None)

    total = len(groups)
    out: list[GroupResult] = []
    try:
        if progress_fn is not None:
            progress_fn(0, total)
        for group in groups:
            previous = finished(group) if finished is not None else None
            if previous is not None:
                out.append(previous)
                describe(f"group {group.index}: done earlier")
                if progress_fn is not None:
                    progress_fn(len(out), total)
                continue
            describe(f"group {group.index}: {len(group.runs)} runs, compiling + running")
            t0 = time.perf_counter()
            if not group.valid:
                result = failed_group(group, "no valid configuration in this group", metric_names)
                result.error = None
            else:
                try:
                    if step_progress:
                        fn = step_progress_fn(group) if step_progress_fn is not None else None
                        result = run_group(group, progress_fn=fn)
                    else:
                        result = run_group(group)
                except Exception as err:  # recorded, not fatal: the other groups still run
                    result = failed_group(group, f"{type(err).__name__}: {err}", metric_names)
                    result.run_s = time.perf_counter() - t0
            if on_done is not None:
                on_done(group, result)
            out.append(result)
            n_ok = sum(r.status == OK for r in result.results)
            describe(f"group {group.index}: {n_ok}/{len(result.results)} ok")
            if progress_fn is not None:
                progress_fn(len(out), total)
    finally:
        for bar in owned:
            bar.close()
    return out


def timed_call(fn: Callable, *args) -> tuple[Any, float | None, float]:
    """(fn(*args) as host values, compile seconds, run seconds). A jitted ``fn`` is compiled
    first so the two are told apart; any other callable (one that shards its inputs over a
    mesh, say) is timed as a whole, compile seconds None."""
    import jax

    compile_s = None
    if hasattr(fn, "lower"):
        t0 = time.perf_counter()
        fn = fn.lower(*args).compile()
        compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.device_get(jax.block_until_ready(fn(*args)))
    return out, compile_s, time.perf_counter() - t0
