"""Progress from inside compiled loops: the calls the host hears under jit, vmap and grad,
nothing traced without a progress_fn, the terminal bar (quiet off a terminal), and the
sweeps' bars that move within a shape group."""

import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax import progress
from vger_jax.progress import ProgressBar, combine

STEPS = 10


def body(c, x):
    c = 0.9 * c + jnp.sin(c) * x
    return c, c.sum()


def loss(c0, progress_fn=None, every=3):
    c, ys = progress.scan(body, c0, jnp.linspace(0.1, 1.0, STEPS), progress_fn=progress_fn, every=every)
    return c.sum() + ys.sum()


class Recorder:
    def __init__(self):
        self.calls = []

    def __call__(self, done, total, scalars=None):
        self.calls.append((done, total) if scalars is None else (done, total, scalars))


def test_no_progress_fn_traces_the_plain_scan():
    c0 = jnp.ones(3)
    plain = jax.make_jaxpr(lambda c: jax.lax.scan(body, c, jnp.linspace(0.1, 1.0, STEPS)))(c0)
    ours = jax.make_jaxpr(lambda c: progress.scan(body, c, jnp.linspace(0.1, 1.0, STEPS)))(c0)
    assert str(plain) == str(ours)
    with_fn = jax.make_jaxpr(lambda c: progress.scan(body, c, jnp.linspace(0.1, 1.0, STEPS), progress_fn=Recorder()))(
        c0
    )
    assert "debug_callback" in str(with_fn) and "debug_callback" not in str(ours)


def test_jit_reports_every_n_steps_ending_at_the_last_and_keeps_the_result():
    rec = Recorder()
    c0 = jnp.ones(3)
    value = jax.block_until_ready(jax.jit(lambda c: loss(c, rec))(c0))
    assert rec.calls == [(4, STEPS), (7, STEPS), (10, STEPS)]
    assert float(value) == pytest.approx(float(jax.jit(loss)(c0)), rel=1e-6)


def test_vmap_calls_once_per_step_not_once_per_batch_element():
    rec = Recorder()
    batch = jnp.ones((7, 3)) * jnp.arange(1.0, 8.0)[:, None]
    values = jax.block_until_ready(jax.jit(jax.vmap(lambda c: loss(c, rec)))(batch))
    assert rec.calls == [(4, STEPS), (7, STEPS), (10, STEPS)]
    assert np.allclose(values, jax.vmap(loss)(batch), rtol=1e-6)


def test_grad_reports_from_the_forward_pass_and_the_gradient_is_unchanged():
    rec = Recorder()
    c0 = jnp.array([0.3, -0.2, 0.5])
    g = jax.block_until_ready(jax.jit(jax.grad(lambda c: loss(c, rec)))(c0))
    assert rec.calls == [(4, STEPS), (7, STEPS), (10, STEPS)]
    assert np.allclose(g, jax.grad(loss)(c0), rtol=1e-6)
    rec.calls.clear()
    jax.block_until_ready(jax.jit(jax.vmap(jax.grad(lambda c: loss(c, rec, every=5))))(jnp.ones((4, 3))))
    assert rec.calls == [(5, STEPS), (10, STEPS)]


def test_reverse_scan_counts_steps_done_and_ordered_callbacks_work():
    rec = Recorder()
    jax.block_until_ready(
        jax.jit(lambda c: progress.scan(body, c, jnp.ones(4), progress_fn=rec, every=2, reverse=True, ordered=True))(
            jnp.ones(2)
        )
    )
    assert rec.calls == [(2, 4), (4, 4)]


def test_report_passes_scalars_as_a_third_argument():
    rec = Recorder()

    def f(c):
        def step(c, t):
            c = c * 0.5
            progress.report(rec, t + 1, 4, every=2, scalars={"loss": c.sum()})
            return c, None

        return jax.lax.scan(step, c, jnp.arange(4))[0]

    jax.block_until_ready(jax.jit(f)(jnp.ones(2)))
    assert [c[:2] for c in rec.calls] == [(2, 4), (4, 4)]
    assert rec.calls[0][2] == {"loss": pytest.approx(0.5)} and rec.calls[1][2] == {"loss": pytest.approx(0.125)}


def test_bad_every_is_refused():
    with pytest.raises(ValueError, match="every must be an int >= 1"):
        progress.scan(body, jnp.ones(2), jnp.ones(3), progress_fn=Recorder(), every=0)
    with pytest.raises(ValueError, match="give xs or length"):
        progress.scan(lambda c, _: (c, None), 0.0, None, progress_fn=Recorder())
    assert progress.default_every(1000) == 50 and progress.default_every(5) == 1


def test_bar_draws_on_a_stream_when_forced_and_is_quiet_off_a_terminal():
    shown = io.StringIO()
    bar = ProgressBar("demo", disable=False, file=shown)
    jax.block_until_ready(jax.jit(lambda c: loss(c, bar))(jnp.ones(3)))
    assert "demo" in shown.getvalue() and "10/10" in shown.getvalue()
    quiet = io.StringIO()  # not a terminal: tqdm's disable=None hides the bar
    bar = ProgressBar("demo", file=quiet)
    jax.block_until_ready(jax.jit(lambda c: loss(c, bar))(jnp.ones(3)))
    assert quiet.getvalue() == "" and bar.done == STEPS


def test_bar_ignores_repeated_and_older_reports_and_forwards_scalars():
    class Writer:
        def __init__(self):
            self.scalars, self.flushed = [], 0

        def add_scalar(self, tag, value, step):
            self.scalars.append((tag, value, step))

        def flush(self):
            self.flushed += 1

    writer = Writer()
    bar = ProgressBar("fit", disable=True, writer=writer, tag_prefix="udf/")
    bar(5, 10, {"loss": 0.5})
    bar(3, 10)  # an older report (a recomputed forward pass, another device)
    assert bar.done == 5
    bar(10, 10, {"loss": 0.25})
    assert writer.scalars == [("udf/loss", 0.5, 5), ("udf/loss", 0.25, 10)] and writer.flushed == 1
    bar(12, 12)  # closed at its total: later reports change nothing
    assert bar.done == 10
    bar.reset()
    bar(2, 4)
    assert bar.done == 2


def test_combine_fans_out_and_gives_two_argument_callables_no_scalars():
    two, three = [], Recorder()
    fn = combine(None, lambda d, t: two.append((d, t)), three)
    fn(1, 2, {"loss": 1.0})
    assert two == [(1, 2)] and three.calls == [(1, 2, {"loss": 1.0})]
    assert combine(None, None) is None and combine(three) is three


# ---------------------------------------------------------------------------- sweeps


def test_udf_sweep_group_reports_its_training_steps_once_per_step():
    from test_sweep import sphere_cloud
    from vger_jax.sweep import udf as udf_sweeps
    from vger_jax.sweep.engine import plan_groups
    from vger_jax.sweep.grid import expand_runs
    from vger_jax.udf import UDFConfig

    tiny = UDFConfig(n_points=100, surface_batch=50, width=8, hidden_layers=1, steps=8, learning_rates=(1e-3,))
    held_out = udf_sweeps.HeldOut.for_config(tiny, n_queries=200)
    runs = expand_runs({"omega0": [15.0, 25.0]}, [0, 1])
    groups = plan_groups(runs, udf_sweeps.UDF_SPACE, lambda run: udf_sweeps.udf_config_for(tiny, run))
    rec = Recorder()
    cloud = sphere_cloud(200)
    with_bar = udf_sweeps.run_udf_group(groups[0], cloud, held_out, progress_fn=rec)
    total = tiny.total_steps
    # 4 configurations in one vmapped fit: one call per reported step, not four.
    assert rec.calls == [(d, total) for d in range(1, total + 1)]
    assert all(r.status == "ok" and np.isfinite(r.metrics["field_mae"]) for r in with_bar.results)


SPHERE_RADIUS = 0.3
STARTS = np.array([[-0.8, 0.05, 0.0], [-0.7, -0.1, 0.1], [0.0, 0.8, 0.0]], np.float32)
GOAL = np.array([0.8, 0.0, 0.0], np.float32)


@pytest.mark.parametrize("steps, every", [(37, 10), (5, 10)])
def test_chunked_rollout_is_the_same_trajectory(steps, every):
    from vger_jax.policy import PolicyConfig, make_policy, rollout, sphere
    from vger_jax.sweep.policy import chunked_trajectories

    policy = make_policy(sphere((0.0, 0.0, 0.0), SPHERE_RADIUS), GOAL, config=PolicyConfig())
    rec = Recorder()
    one = lambda s: chunked_trajectories(
        policy, s, steps=steps, dt=0.05, integrator="rk4", goal_tolerance=0.05, progress_fn=rec, every=every
    )
    chunked = jax.jit(jax.vmap(one))(jnp.asarray(STARTS))
    whole = rollout(
        policy, jnp.asarray(STARTS), steps=steps, dt=0.05, integrator="rk4", goal_tolerance=0.05
    ).trajectories
    # Same operations in the same order: only XLA's fusion choices may differ.
    assert np.allclose(chunked, whole, atol=1e-6)
    expected = [steps] if steps < every else list(range(steps % every + every, steps + 1, every))
    assert rec.calls == [(d, steps) for d in expected]


def test_run_groups_gives_each_group_a_step_progress_and_reports_groups():
    from vger_jax.sweep.engine import OK, Group, GroupResult, RunResult, run_groups
    from vger_jax.sweep.grid import Run

    groups = [Group(i, {"steps": i}, [Run(index=i, values={}, seed=0)], [object()], [None]) for i in range(3)]
    seen = []

    def run_group(group, progress_fn=None):
        progress_fn(5, 5)
        return GroupResult(group.index, group.key, [group.index], [RunResult(OK, "", {})])

    def step_fn(group):
        return lambda d, t: seen.append((group.index, d, t))

    outer = Recorder()
    run_groups(groups, run_group, metric_names=[], progress_fn=outer, step_progress=True, step_progress_fn=step_fn)
    assert seen == [(0, 5, 5), (1, 5, 5), (2, 5, 5)]
    assert outer.calls == [(0, 3), (1, 3), (2, 3), (3, 3)]
    # The default step bar, off a terminal (pytest captures stderr): no bar at all, so the
    # group's compiled loop gets progress_fn=None and has no callback.
    given = []
    run_groups(
        groups,
        lambda g, progress_fn=None: given.append(progress_fn) or run_group(g, lambda d, t: None),
        metric_names=[],
        progress=True,
        step_progress=True,
    )
    assert given == [None, None, None]


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_is_none_where_it_would_draw_nothing(monkeypatch):
    import logging
    import sys

    monkeypatch.setattr(sys, "stderr", io.StringIO())  # not a terminal
    assert progress.progress_bar("x") is None and not progress.bar_shows()
    assert isinstance(progress.progress_bar("x", disable=False), ProgressBar)  # forced
    writer = type("W", (), {"add_scalar": lambda self, *a: None})()
    assert isinstance(progress.progress_bar("x", writer=writer), ProgressBar)  # the scalars still go somewhere
    monkeypatch.setattr(sys, "stderr", _Terminal())
    assert isinstance(progress.progress_bar("x"), ProgressBar) and progress.bar_shows()
    assert progress.progress_bar("x", enabled=False) is None
    logger = logging.getLogger("vger_jax")
    monkeypatch.setattr(logger, "level", logging.WARNING)  # what the CLI's -q sets
    assert progress.progress_bar("x") is None


def test_rollout_without_progress_compiles_no_host_callback():
    import importlib

    from vger_jax.policy import PolicyConfig, make_policy, sphere

    rollout_module = importlib.import_module("vger_jax.policy.rollout")  # the package's `rollout` is the function

    policy = make_policy(sphere((0.0, 0.0, 0.0), SPHERE_RADIUS), GOAL, config=PolicyConfig())
    args = (policy, jnp.asarray(STARTS), jnp.float32(0.05), jnp.float32(0.05), jnp.int32(0))
    static = {"steps": 40, "integrator": "rk4", "remat_chunk": None}
    lowered = lambda every: rollout_module._rollout_jit.lower(*args, **static, progress_every=every).as_text().lower()
    assert "callback" not in lowered(0)
    assert "callback" in lowered(10)  # the check can fail: with reports, the custom call is there


def test_a_report_reads_its_operand_through_numpy():
    # The host side turns the callback's jax.Array into ints at once (iterating it would
    # dispatch one indexing op per element, most of a report's cost).
    assert progress._ints(jnp.array([7, 30], jnp.int32)) == [7, 30]
    seen = []
    token = progress.HOOKS.register(lambda d, t: seen.append((d, t)), 30)
    try:
        progress.HOOKS.dispatch(jnp.array([token, 12], jnp.int32))
    finally:
        progress.HOOKS.release(token)
    assert seen == [(12, 30)] and all(type(v) is int for v in seen[0])


def test_progress_benchmark_runs_tiny_and_checks_its_variants_agree(tmp_path):
    import importlib.util
    import json
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "experiments" / "bench_progress.py"
    spec = importlib.util.spec_from_file_location("bench_progress", script)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(script.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(script.parent))
    out = tmp_path / "bench.json"
    payload = module.main(
        [
            "--batch",
            "3",
            "--steps",
            "12",
            "--repeats",
            "1",
            "--width",
            "8",
            "--layers",
            "1",
            "--machine",
            "test",
            "--out",
            str(out),
        ]
    )
    assert json.loads(out.read_text())["steps"] == 12
    assert payload["same_trajectories"] and set(payload["overhead"]) == {
        "progress",
        "progress_every_step",
        "sweep_chunks",
        "rollout_progress",
    }
    # Calls seen: the default reporting (every step at 12 steps) and every step, each per call
    # (compile + 1 repeat), and the sweep's 1-step chunks (12 // 20 -> 1): one call per reported
    # step, not one per start; and rollout(progress_fn=) reporting every step (12 // 20 -> 1).
    assert payload["callbacks_seen"] == 2 * (12 + 12 + 12 + 12)
