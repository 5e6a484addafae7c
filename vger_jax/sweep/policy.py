"""Policy sweeps: a grid over the metric's gains (k, β, ε), the goal attractor (gain, speed
bound) and the rollout's dt, goal tolerance and robot radius, in one ``jit(vmap(...))``.

Every one of those is an array argument of ``MetricPolicy`` / ``GoalAttractor`` / ``rollout``,
so any number of values share one compiled program; the number of steps and the integrator
are static (one compile each). A configuration is evaluated on a ``PolicyProblem``: a
distance field and random starts in free space paired with goals; the seed draws the starts.

Metrics per configuration (``vger_jax.metrics.trajectory``): success rate (goal reached
within the tolerance, clearance never below the robot radius), collision rate, reached
rate, min clearance (over every start and time; signed where the field has ``signed``,
like the analytic scenes), mean of the per-trajectory clearance, mean path length and mean
path length over the straight-line distance.

The policy's frame (``PolicyConfig.frame``, as ``vger rollout``): on a field that stores its
normalisation (a UDF) k, beta, eps, max_speed, the goal tolerance, the robot radius and the
reported clearances and path lengths are in its normalised units by default ("field"); on
the synthetic scenes' exact geometry (already normalised) the two frames coincide.

Guidance (``guidance="geodesic"``, beyond the paper; default "none", the paper's attractor):
the base DS is ``GeodesicGuidance`` over one grid of the problem's field (``SweepGuidance``,
built once per sweep), with one distance map per (clearance r, goal): r follows each
configuration's k, beta, eps (``guidance_clearance``), so configurations that share them share
maps. A configuration whose goal the map cannot reach is recorded failed with the reason.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax import layout, progress
from vger_jax.metrics.trajectory import clearance, goal_reached, path_length
from vger_jax.numerics import safe_norm
from vger_jax.policy.base import GoalAttractor
from vger_jax.policy.guidance import (
    GoalUnreachableError,
    GuidanceConfig,
    GuidanceGrid,
    geodesic_guidance,
    guidance_clearance,
    guidance_grid,
)
from vger_jax.policy.metric import MetricPolicy, PolicyConfig, field_frame_scale
from vger_jax.policy.rollout import INTEGRATORS, rollout
from vger_jax.sweep.engine import FAILED, OK, Group, GroupResult, RunResult, timed_call
from vger_jax.sweep.grid import Run, SweepSpace, field_types


@dataclasses.dataclass(frozen=True)
class RolloutSettings:
    """How each configuration is rolled out and scored (defaults: ``vger rollout``'s)."""

    steps: int = 1000  # integration steps T (static: one compile per value)
    dt: float = 0.01  # step size, time units
    integrator: Literal["euler", "rk4"] = "rk4"  # static
    goal_tolerance: float = 0.02  # a trajectory this close to its goal has arrived (field units)
    robot_radius: float = 0.02  # collision when the clearance falls below this (field units)

    def __post_init__(self):
        errors = []
        if not isinstance(self.steps, int) or self.steps < 1:
            errors.append(f"steps must be an integer >= 1 (got {self.steps!r})")
        if not (math.isfinite(self.dt) and self.dt > 0):
            errors.append(f"dt must be finite and > 0 (got {self.dt})")
        if self.integrator not in INTEGRATORS:
            errors.append(f"integrator must be one of {INTEGRATORS} (got {self.integrator!r})")
        if not (math.isfinite(self.goal_tolerance) and self.goal_tolerance >= 0):
            errors.append(f"goal_tolerance must be finite and >= 0 (got {self.goal_tolerance})")
        if not math.isfinite(self.robot_radius):
            errors.append(f"robot_radius must be finite (got {self.robot_radius})")
        if errors:
            raise ValueError("invalid RolloutSettings: " + "; ".join(errors))


def check_policy_config(config: PolicyConfig) -> None:
    """ValueError unless every gain of ``config`` is finite and > 0 (``make_policy``'s and
    ``goal_attractor``'s checks, without building a policy)."""
    bad = [
        f"{name} must be finite and > 0 (got {getattr(config, name)})"
        for name in ("k", "beta", "eps", "gain", "max_speed")
        if not (math.isfinite(getattr(config, name)) and getattr(config, name) > 0)
    ]
    if bad:
        raise ValueError("invalid PolicyConfig: " + "; ".join(bad))


GUIDANCE_CHOICES = ("none", "geodesic")
POLICY_ARRAY_SETTINGS = ("k", "beta", "eps", "gain", "max_speed", "dt", "goal_tolerance", "robot_radius")
POLICY_STATIC_SETTINGS = ("steps", "integrator")
POLICY_SPACE = SweepSpace(
    kind="policy",
    array_names=POLICY_ARRAY_SETTINGS,
    static_names=POLICY_STATIC_SETTINGS,
    types=field_types(PolicyConfig, RolloutSettings),
    not_sweepable={
        "seed": "give the number of start sets with --seeds N (each seed draws new random starts)",
        "frame": "the frame is the sweep's (PolicyConfig.frame, the field's normalised units by default), not a grid axis",
    },
)
POLICY_METRICS = (
    "success_rate",
    "collision_rate",
    "reached_rate",
    "min_clearance",
    "mean_clearance",
    "mean_path_length",
    "mean_path_ratio",
)
PRIMARY_METRIC = ("success_rate", "max")

TRACE_COUNT = [0]  # incremented when the evaluation is traced: lets tests count compiles


@dataclasses.dataclass(frozen=True)
class PolicyConfiguration:
    """One run's full settings: the policy's and the rollout's."""

    policy: PolicyConfig
    rollout: RolloutSettings
    seed: int


def policy_config_for(base_policy: PolicyConfig, base_rollout: RolloutSettings, run: Run) -> PolicyConfiguration:
    """``run``'s configuration: the bases with the grid's values; ValueError if invalid."""
    policy_names = {f.name for f in dataclasses.fields(PolicyConfig)}
    policy = dataclasses.replace(base_policy, **{k: v for k, v in run.values.items() if k in policy_names})
    settings = dataclasses.replace(base_rollout, **{k: v for k, v in run.values.items() if k not in policy_names})
    check_policy_config(policy)
    return PolicyConfiguration(policy, settings, run.seed)


# ---------------------------------------------------------------------------- problems


@dataclasses.dataclass(frozen=True, eq=False)
class PolicyProblem:
    """A distance field and how to draw start/goal pairs on it.

    field: distance-field pytree, field(x) (..., 3) -> (...) (``signed`` used where present);
    goals: (G, 3) goals, each start gets one in turn; lo, hi: (3,) box of the random starts;
    n_starts: starts per seed; min_start_clearance, min_goal_distance: starts at least this
    far from the surface and from their goal; starts: fixed (B, 3) starts instead (goals then
    (B, 3), one per start; every seed uses them). All lengths in the field's units (``frame``).
    """

    field: Any
    goals: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_starts: int = 32
    min_start_clearance: float = 0.05
    min_goal_distance: float = 0.08
    starts: np.ndarray | None = None
    source: str = ""
    frame: str = "the field's units"
    synthetic: bool = False

    def starts_and_goals(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(starts (B, 3), goals (B, 3)) float32 for ``seed``."""
        goals = np.atleast_2d(np.asarray(self.goals, np.float64))
        if self.starts is not None:
            starts = np.atleast_2d(np.asarray(self.starts, np.float64))
            if len(goals) == 1:
                goals = np.repeat(goals, len(starts), 0)
            if goals.shape != starts.shape:
                raise ValueError(
                    f"fixed starts {starts.shape} need one goal or one goal per start, got goals {goals.shape}"
                )
            return starts.astype(np.float32), goals.astype(np.float32)
        from vger_jax.policy.starts import sample_starts

        counts = [self.n_starts // len(goals) + (i < self.n_starts % len(goals)) for i in range(len(goals))]
        starts, paired = [], []
        for i, (goal, n) in enumerate(zip(goals, counts)):
            if n == 0:
                continue
            sub_seed = int(np.random.SeedSequence([int(seed), i]).generate_state(1)[0])
            s = sample_starts(
                self.field,
                n,
                self.lo,
                self.hi,
                goal=goal,
                min_clearance=self.min_start_clearance,
                min_goal_distance=self.min_goal_distance,
                seed=sub_seed,
            )
            starts.append(s)
            paired.append(np.repeat(goal[None], n, 0))
        return np.concatenate(starts).astype(np.float32), np.concatenate(paired).astype(np.float32)

    def describe(self) -> dict:
        return {
            "source": self.source,
            "frame": self.frame,
            "synthetic": self.synthetic,
            "goals": np.asarray(self.goals).tolist(),
            "box": [np.asarray(self.lo).tolist(), np.asarray(self.hi).tolist()],
            "n_starts": int(self.n_starts) if self.starts is None else len(np.atleast_2d(self.starts)),
            "min_start_clearance": self.min_start_clearance,
            "min_goal_distance": self.min_goal_distance,
            "fixed_starts": None if self.starts is None else np.asarray(self.starts).tolist(),
            "signed_clearance": hasattr(self.field, "signed"),
        }


def scene_problem(
    name: str, *, goal=None, n_starts: int = 32, min_start_clearance: float = 0.05, min_goal_distance: float = 0.08
) -> PolicyProblem:
    """A problem on the exact geometry of the synthetic scene ``name``, in its normalised
    frame: the region of interest centred and scaled so its longest side spans [-1, 1] (where
    the paper's k = 20, β = 100 apply). goal: (3,) world metres, or None for the scene's task
    goals (each start gets one in turn)."""
    from vger_jax.cloud import Similarity
    from vger_jax.scenes import field_in_normalized_frame, get_scene

    scene = get_scene(name)
    sim = Similarity(center=(scene.bounds_min + scene.bounds_max) / 2.0, scale=scene.extent / 2.0)
    goals = scene.goals if goal is None else np.asarray(goal, np.float64).reshape(1, 3)
    return PolicyProblem(
        field=field_in_normalized_frame(scene.field, sim),
        goals=sim.to_normalized(goals),
        lo=sim.to_normalized(scene.bounds_min),
        hi=sim.to_normalized(scene.bounds_max),
        n_starts=n_starts,
        min_start_clearance=min_start_clearance,
        min_goal_distance=min_goal_distance,
        source=f"scene {name} (exact geometry)",
        frame=f"scene {name} normalised: x_n = (x - {sim.center.tolist()}) / {sim.scale:g} m",
        synthetic=True,
    )


def udf_problem(
    udf_dir, *, goal, n_starts: int = 32, min_start_clearance: float = 0.05, min_goal_distance: float = 0.08
) -> PolicyProblem:
    """A problem on the trained UDF of a ``vger fit`` folder, in the cloud's units (as
    ``vger rollout``): starts in the training points' bounding box with the goal, 10% larger
    ([-1, 1]³ without points)."""
    from vger_jax.udf.model import load_udf_and_points

    if goal is None:
        raise ValueError("a policy sweep on a UDF folder needs a goal (3 numbers, the cloud's units)")
    goal = np.asarray(goal, np.float64).reshape(-1)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be 3 finite numbers, got {goal.tolist()}")
    from vger_jax.policy.starts import start_box

    field, points = load_udf_and_points(udf_dir)
    lo, hi = start_box(points, goal)  # the box `vger rollout` draws its random starts in
    synthetic = _fit_is_synthetic(Path(udf_dir))
    return PolicyProblem(
        field=field,
        goals=goal[None],
        lo=lo,
        hi=hi,
        n_starts=n_starts,
        min_start_clearance=min_start_clearance,
        min_goal_distance=min_goal_distance,
        source=f"UDF folder {Path(udf_dir).name}",
        frame="the UDF's normalised units (PolicyConfig.frame 'field'; starts, goals and the box in the cloud's units)",
        synthetic=synthetic,
    )


def _fit_is_synthetic(udf_dir: Path) -> bool:
    import json

    try:
        return bool(json.loads((udf_dir / layout.FIT_METRICS_FILE).read_text()).get("synthetic", False))
    except (OSError, ValueError):
        return False


# ---------------------------------------------------------------------------- the pure evaluation


class PolicyHyper(NamedTuple):
    """The array-valued settings of one configuration (a leading axis C when batched)."""

    k: Any
    beta: Any
    eps: Any
    gain: Any
    max_speed: Any
    dt: Any
    goal_tolerance: Any
    robot_radius: Any
    # World units per policy unit (``PolicyConfig.frame``); None: 1 (world units).
    frame_scale: Any = None

    @classmethod
    def of(cls, c: PolicyConfiguration, frame_scale: float = 1.0) -> PolicyHyper:
        p, r = c.policy, c.rollout
        return cls(
            *(
                np.asarray(v, np.float32)
                for v in (p.k, p.beta, p.eps, p.gain, p.max_speed, r.dt, r.goal_tolerance, r.robot_radius, frame_scale)
            )
        )


class PolicySweepInputs(NamedTuple):
    """hyper; starts, goals (B, 3): one configuration's problems (leading axis C when batched);
    guided sweeps: guidance, a ``GeodesicGuidance`` with one map per goal (leading axis G),
    and goal_index (B,) int32, each start's map."""

    hyper: PolicyHyper
    starts: Any
    goals: Any
    goal_index: Any = None
    guidance: Any = None


def chunked_trajectories(
    policy,
    start,
    *,
    steps: int,
    dt,
    integrator: str,
    goal_tolerance,
    progress_fn: progress.ProgressFn | None = None,
    every: int | None = None,
):
    """``rollout(policy, start, ...).trajectories`` (T+1, 3), reporting ``progress_fn(step,
    steps)`` every ``every`` steps from inside the compiled loop.

    The horizon runs as a ``vger_jax.progress.scan`` over chunks of ``every`` steps (after a
    first shorter chunk where ``every`` does not divide ``steps``), each a ``rollout`` from
    where the last one ended. That is the same trajectory: a rollout holds
    still once within ``goal_tolerance`` of the goal, and a chunk that starts there holds
    still from its step 0 — the same rule. progress_fn None: one ``rollout`` call. every:
    default ``progress.default_every(steps)`` (20 chunks: a chunk's start and end add a few
    field evaluations, about 1.5 % more with RK4 at 20 chunks).
    """
    if progress_fn is None:
        return rollout(
            policy, start, steps=steps, dt=dt, integrator=integrator, goal_tolerance=goal_tolerance
        ).trajectories
    every = progress.default_every(steps) if every is None else int(every)
    n_chunks, remainder = divmod(steps, every)
    run = lambda x, n: rollout(
        policy, x, steps=n, dt=dt, integrator=integrator, goal_tolerance=goal_tolerance
    ).trajectories[1:]
    pieces, x = [start[None]], start
    if remainder:  # first, so the last report comes from the last step of the loop (callbacks are unordered)
        head = run(start, remainder)
        pieces.append(head)
        x = head[-1]
        if not n_chunks:
            progress.report(progress_fn, jnp.asarray(steps), steps, every=steps)
    if n_chunks:

        def chunk(x, _):
            xs = run(x, every)
            return xs[-1], xs

        # The chunk scan counts chunks; the report is in steps.
        per_chunk = lambda done, total: progress_fn(remainder + done * every, steps)
        _, xs = progress.scan(chunk, x, None, n_chunks, progress_fn=per_chunk, every=1)
        pieces.append(xs.reshape(n_chunks * every, 3))
    return jnp.concatenate(pieces, 0)


def make_policy_evaluation(
    steps: int, integrator: str, *, progress_fn: progress.ProgressFn | None = None, every: int | None = None
):
    """``evaluate(field, inputs: PolicySweepInputs) -> metrics`` for one configuration: the
    metric policy around ``field`` with the configuration's gains, rolled out from every start
    towards its goal for ``steps`` steps. Pure: ``jax.vmap`` it over ``inputs``.
    progress_fn: ``progress_fn(step, steps)`` every ``every`` rollout steps, one call per step
    for every start and configuration together (``chunked_trajectories``)."""

    def evaluate(field, inputs: PolicySweepInputs) -> dict:
        TRACE_COUNT[0] += 1  # trace-time side effect
        h = inputs.hyper
        dtype = inputs.starts.dtype
        cast = lambda v: jnp.asarray(v, dtype)
        scale = cast(1.0 if h.frame_scale is None else h.frame_scale)
        policy = MetricPolicy(
            field=field,
            base=GoalAttractor(inputs.goals[0], cast(h.gain), cast(h.max_speed) * scale),
            k=cast(h.k),
            beta=cast(h.beta),
            eps=cast(h.eps),
            frame_scale=scale,
        )

        def aimed(goal, gi):
            if inputs.guidance is None:
                return policy.with_goal(goal)
            # The map of this start's goal; the attractor (speed profile, blend) with this
            # configuration's gain and speed. The map was built for this goal (not re-aimed).
            base = jax.tree.map(lambda a: a[gi], inputs.guidance)
            base = base.replace(attractor=GoalAttractor(goal, cast(h.gain), cast(h.max_speed) * scale))
            sides = base.source.config.metric_sides if base.source is not None else "both"
            return policy.replace(base=base, relax_radius=base.relax_radius, sides=sides)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

        goal_index = jnp.zeros(inputs.starts.shape[0], jnp.int32) if inputs.goal_index is None else inputs.goal_index

        def one(start, goal, gi):
            return chunked_trajectories(
                aimed(goal, gi),
                start,
                steps=steps,
                dt=h.dt,
                integrator=integrator,
                goal_tolerance=h.goal_tolerance,
                progress_fn=progress_fn,
                every=every,
            )

        traj = jax.vmap(one)(inputs.starts, inputs.goals, goal_index)  # (B, T+1, 3)
        finite = jnp.all(jnp.isfinite(traj), axis=(1, 2))
        # Lengths in the policy's frame: tolerance and radius are, and so are the metrics.
        clear = clearance(traj, field) / scale  # (B,) signed where the field has it
        reached = jax.vmap(lambda t, g: goal_reached(t, g, h.goal_tolerance * scale))(traj, inputs.goals)
        collided = clear < h.robot_radius
        length = path_length(traj) / scale
        straight = safe_norm(inputs.starts - inputs.goals) / scale
        return {
            "success_rate": jnp.mean(reached & ~collided),
            "collision_rate": jnp.mean(collided),
            "reached_rate": jnp.mean(reached),
            "min_clearance": jnp.min(clear),
            "mean_clearance": jnp.mean(clear),
            "mean_path_length": jnp.mean(length),
            "mean_path_ratio": jnp.mean(length / jnp.maximum(straight, 1e-12)),
            "nonfinite_trajectories": jnp.sum(~finite),
            "finite": jnp.all(finite),
        }

    return evaluate


def policy_sweep_function(
    steps: int, integrator: str, *, progress_fn: progress.ProgressFn | None = None, every: int | None = None
):
    """The sweep core ``f(field, inputs) -> metrics``: ``jax.jit(jax.vmap(evaluate))`` over a
    leading configuration axis of ``inputs``, the field shared. Row i of the output depends
    only on row i of the inputs, so the axis can be sharded (``vger_jax.parallel.batch_map``,
    the field replicated). progress_fn, every: the rollout steps' progress."""
    evaluate = make_policy_evaluation(steps, integrator, progress_fn=progress_fn, every=every)
    return jax.jit(jax.vmap(evaluate, in_axes=(None, 0)))


def problem_frame_scale(problem: PolicyProblem, config: PolicyConfig) -> float:
    """World units per policy unit of ``problem``'s field under ``config.frame``."""
    scale = field_frame_scale(problem.field) if config.frame == "field" else None
    return 1.0 if scale is None else float(np.asarray(scale))


@dataclasses.dataclass(eq=False)
class SweepGuidance:
    """Geodesic guidance for a policy sweep: one ``GuidanceGrid`` of the problem's field over
    its start box (grown by ``box_pad`` of its largest side on every side), and the distance
    maps built so far, one per (r, goal) (``maps``)."""

    grid: GuidanceGrid
    config: GuidanceConfig
    maps: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def for_problem(
        cls,
        problem: PolicyProblem,
        config: GuidanceConfig | None = None,
        *,
        policy_config: PolicyConfig | None = None,
        box_pad: float = 0.1,
    ) -> SweepGuidance:
        config = config or GuidanceConfig()
        lo, hi = np.asarray(problem.lo, np.float64), np.asarray(problem.hi, np.float64)
        goals = np.atleast_2d(np.asarray(problem.goals, np.float64))
        lo, hi = np.minimum(lo, goals.min(0)), np.maximum(hi, goals.max(0))
        pad = box_pad * float(np.max(hi - lo))
        scale = problem_frame_scale(problem, policy_config or PolicyConfig())
        grid = guidance_grid(problem.field, lo - pad, hi + pad, resolution=config.resolution, frame_scale=scale)
        return cls(grid, config)

    def map_for(self, policy: PolicyConfig, goal: np.ndarray):
        """The ``GeodesicGuidance`` towards ``goal`` for ``policy``'s k, beta, eps (cached);
        raises ``GoalUnreachableError`` as ``geodesic_guidance`` does."""
        r = guidance_clearance(policy.k, policy.beta, policy.eps, self.config)
        key = (round(r, 12), tuple(np.asarray(goal, np.float64).round(9).tolist()))
        if key not in self.maps:
            try:
                self.maps[key] = geodesic_guidance(self.grid, goal, r=r, config=self.config)
            except GoalUnreachableError as err:
                self.maps[key] = err
        if isinstance(self.maps[key], GoalUnreachableError):
            raise self.maps[key]
        return self.maps[key]

    def describe(self) -> dict:
        return {
            "guidance_config": self.config.to_dict(),
            "grid_resolution": list(self.grid.shape),
            "grid_box": [
                self.grid.origin.tolist(),
                (self.grid.origin + self.grid.spacing * (np.asarray(self.grid.shape) - 1)).tolist(),
            ],
            "grid_build_s": float(self.grid.seconds),
            "frame_scale": float(self.grid.frame_scale),
        }


def _stack(trees: Sequence[Any]):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def policy_inputs(
    problem: PolicyProblem, configs: Sequence[PolicyConfiguration], guidance: SweepGuidance | None = None
) -> PolicySweepInputs:
    """Stacked inputs (leading axis C); the starts of each seed are drawn once. guidance: the
    maps of each configuration's goals (``GoalUnreachableError`` when one cannot be built)."""
    per_seed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for c in configs:
        if c.seed not in per_seed:
            per_seed[c.seed] = problem.starts_and_goals(c.seed)
    scales = [problem_frame_scale(problem, c.policy) for c in configs]
    hyper = PolicyHyper(*(np.stack(v) for v in zip(*(PolicyHyper.of(c, s) for c, s in zip(configs, scales)))))
    starts = np.stack([per_seed[c.seed][0] for c in configs])
    goals = np.stack([per_seed[c.seed][1] for c in configs])
    if guidance is None:
        return PolicySweepInputs(hyper, starts, goals)
    unique = np.unique(goals.reshape(-1, 3), axis=0)
    index = np.stack([[int(np.flatnonzero(np.all(unique == g, axis=1))[0]) for g in row] for row in goals])
    maps = [[guidance.map_for(c.policy, g) for g in unique] for c in configs]
    common = maps[0][0].source  # one grid: equal static parts, one compile
    maps = _stack([_stack([m.replace(source=common) for m in row]) for row in maps])
    return PolicySweepInputs(hyper, starts, goals, index.astype(np.int32), maps)


def interpret_policy_metrics(raw: dict, i: int) -> RunResult:
    metrics = {m: float(raw[m][i]) for m in POLICY_METRICS}
    if bool(raw["finite"][i]):
        return RunResult(OK, "", metrics)
    n = int(raw["nonfinite_trajectories"][i])
    return RunResult(FAILED, f"{n} trajectories with non-finite states", {m: None for m in POLICY_METRICS})


def run_policy_group(
    group: Group,
    problem: PolicyProblem,
    *,
    sweep_fn=None,
    progress_fn: progress.ProgressFn | None = None,
    guidance: SweepGuidance | None = None,
) -> GroupResult:
    """Rolls out every valid configuration of ``group`` in one ``jit(vmap(...))`` call.
    sweep_fn: a replacement for ``policy_sweep_function`` (same arguments; passed
    ``progress_fn`` only when one is given). progress_fn: ``progress_fn(step, steps)`` from
    inside the group's rollouts, so a bar moves within the group. guidance: geodesic
    guidance (``SweepGuidance``); a configuration whose map cannot reach its goal fails."""
    valid = list(group.valid)
    errors = list(group.errors)
    if guidance is not None:
        per_seed: dict[int, np.ndarray] = {}
        for i in list(valid):
            c = group.configs[i]
            if c.seed not in per_seed:
                per_seed[c.seed] = problem.starts_and_goals(c.seed)[1]
            try:
                for g in np.unique(per_seed[c.seed], axis=0):
                    guidance.map_for(c.policy, g)
            except GoalUnreachableError as err:
                valid.remove(i)
                errors[i] = f"guidance: {err}"
    configs = [group.configs[i] for i in valid]
    if not configs:
        failed: list[RunResult] = [RunResult(FAILED, err or "", {m: None for m in POLICY_METRICS}) for err in errors]
        return GroupResult(group.index, group.key, [r.index for r in group.runs], failed, info={})
    inputs = policy_inputs(problem, configs, guidance)
    settings = configs[0].rollout
    extra: dict[str, Any] = {} if progress_fn is None else {"progress_fn": progress_fn}
    fn = (sweep_fn or policy_sweep_function)(settings.steps, settings.integrator, **extra)
    raw, compile_s, run_s = timed_call(fn, problem.field, inputs)
    results: list[RunResult | None] = [None] * len(group.runs)
    for j, i in enumerate(valid):
        results[i] = interpret_policy_metrics(raw, j)
    for i, err in enumerate(errors):
        if err is not None:
            results[i] = RunResult(FAILED, err, {m: None for m in POLICY_METRICS})
    info = {
        "steps": settings.steps,
        "integrator": settings.integrator,
        "guidance": "none" if guidance is None else "geodesic",
        "configurations_vmapped": len(configs),
        "starts_per_configuration": int(inputs.starts.shape[1]),
    }
    return GroupResult(
        group.index,
        group.key,
        [r.index for r in group.runs],
        results,  # pyright: ignore[reportArgumentType]  (every slot is filled above)
        compile_s=compile_s,
        run_s=run_s,
        info=info,
    )
