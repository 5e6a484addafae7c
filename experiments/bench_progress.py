"""The cost of progress inside a compiled loop: a rollout-sized scan with and without it.

The loop is a rollout: B starts × T steps of the metric policy (RK4, the paper's gains)
around the paper's SIREN (3 sine layers × 256, ω0 = 25, random reference initialisation:
speed does not depend on the weights' values), vmapped over the starts, one ``lax.scan``
over time. Variants, each jitted once and timed alternately (so drifting load from other
processes hits them alike):

* ``plain``: ``vger_jax.progress.scan`` with ``progress_fn=None`` (that is ``lax.scan``);
* ``progress``: the same scan reporting to a host callback every ``T // 20`` steps (the
  default), the callback a disabled ``ProgressBar`` (the host work a quiet bar does);
* ``progress_every_step``: reporting every step (the worst case, for scale);
* ``sweep_chunks``: the policy sweep's ``chunked_trajectories`` (a scan over chunks of
  ``rollout`` calls, reporting per chunk) against one ``rollout`` call;
* ``rollout_progress``: ``rollout(..., progress_fn=bar)`` (what ``vger rollout`` runs: the hook
  reached through a registered token, reporting every ``T // 20`` steps) against ``rollout``.

Overhead = the median over rounds of (variant / its baseline in the same round) − 1 of the
process's CPU seconds per call (steadier than wall time where other processes share the cores;
wall-time overheads are kept as well). Every round runs all variants, the order rotated.
Target: <= 3 % for the default reporting.
Also checks that every variant gives the same trajectories as ``plain``.

    python experiments/bench_progress.py --quick --out benchmarks/bench_progress_cpu_quick.json
    python experiments/bench_progress.py --out benchmarks/bench_progress_gpu.json          # on a GPU

Timings on a shared machine are contaminated by other processes: the JSON records the
machine's description given with --machine and the CPU affinity (``taskset -c 0 python ...``
pins the run to one core, which takes thread scheduling out of the comparison).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import vger_jax  # noqa: F401  (sets the project's XLA flags before jax starts)

# isort: split

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import environment, git_commit  # noqa: E402
from vger_jax import progress  # noqa: E402
from vger_jax.policy import PolicyConfig, integrate_step, make_policy, rollout  # noqa: E402
from vger_jax.storage import atomic_write_json  # noqa: E402
from vger_jax.sweep.policy import chunked_trajectories  # noqa: E402
from vger_jax.udf import UDFConfig  # noqa: E402
from vger_jax.udf.model import init_udf  # noqa: E402

TARGET_OVERHEAD = 0.03  # the bound on the default reporting's cost
SAME_TRAJECTORY_ATOL = 1e-5  # variants run the same operations; XLA may fuse them differently


def make_problem(batch: int, width: int, layers: int, seed: int = 0):
    field = init_udf(jax.random.key(seed), UDFConfig(width=width, hidden_layers=layers))
    goal = jnp.array([0.6, 0.0, 0.0], jnp.float32)
    starts = jax.random.uniform(jax.random.key(seed + 1), (batch, 3), jnp.float32, -0.8, 0.8)
    return make_policy(field, goal, config=PolicyConfig()), starts


def make_variants(policy, steps: int, dt: float, tolerance: float):
    quiet = progress.ProgressBar("bench", disable=True)
    calls = [0]

    def counted(done, total):
        calls[0] += 1
        quiet(done, total)

    def scanned(progress_fn, every):
        def one(start):
            def body(x, _):
                x_next, _ = integrate_step(policy, x, dt, "rk4")
                return x_next, x_next

            _, xs = progress.scan(body, start, None, steps, progress_fn=progress_fn, every=every)
            return xs

        return jax.jit(jax.vmap(one))

    def chunked():
        one = lambda s: chunked_trajectories(
            policy, s, steps=steps, dt=dt, integrator="rk4", goal_tolerance=tolerance, progress_fn=counted
        )
        return jax.jit(jax.vmap(one))

    def whole():
        return jax.jit(
            lambda s: rollout(policy, s, steps=steps, dt=dt, integrator="rk4", goal_tolerance=tolerance).trajectories
        )

    def whole_with_progress():
        return lambda s: (
            rollout(
                policy, s, steps=steps, dt=dt, integrator="rk4", goal_tolerance=tolerance, progress_fn=counted
            ).trajectories
        )

    variants = {
        "plain": scanned(None, None),
        "progress": scanned(counted, None),
        "progress_every_step": scanned(counted, 1),
        "rollout": whole(),
        "sweep_chunks": chunked(),
        "rollout_progress": whole_with_progress(),
    }
    return variants, calls


def run(
    batch: int, steps: int, repeats: int, width: int, layers: int, dt: float = 0.01, tolerance: float = 0.02
) -> dict:
    policy, starts = make_problem(batch, width, layers)
    variants, calls = make_variants(policy, steps, dt, tolerance)
    compile_s, outputs = {}, {}
    for name, fn in variants.items():
        t0 = time.perf_counter()
        outputs[name] = np.asarray(jax.block_until_ready(fn(starts)))
        compile_s[name] = time.perf_counter() - t0
    times: dict[str, list[float]] = {name: [] for name in variants}
    cpu: dict[str, list[float]] = {name: [] for name in variants}
    names = list(variants)
    for i in range(repeats):  # interleaved, the order rotated each round: load drift favours none
        for name in names[i % len(names) :] + names[: i % len(names)]:
            fn = variants[name]
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn(starts))
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    median = {name: float(np.median(t)) for name, t in times.items()}
    median_cpu = {name: float(np.median(t)) for name, t in cpu.items()}
    same = {
        "progress": float(np.abs(outputs["progress"] - outputs["plain"]).max()),
        "progress_every_step": float(np.abs(outputs["progress_every_step"] - outputs["plain"]).max()),
        "sweep_chunks": float(np.abs(outputs["sweep_chunks"] - outputs["rollout"]).max()),
        "rollout_progress": float(np.abs(outputs["rollout_progress"] - outputs["rollout"]).max()),
    }

    pairs = {
        "progress": "plain",
        "progress_every_step": "plain",
        "sweep_chunks": "rollout",
        "rollout_progress": "rollout",
    }

    def overheads(t):
        # The median over rounds of (variant / its baseline in the same round) - 1: each ratio
        # pairs two calls made moments apart, so a load change between rounds cancels.
        return {v: float(np.median(np.asarray(t[v]) / np.asarray(t[b])) - 1.0) for v, b in pairs.items()}

    # CPU seconds of this process (all its threads) leave out the time other processes hold
    # the cores, so on a shared machine they are the steadier measure; wall time is kept too.
    # On an accelerator the host's CPU time is not the work (the device does it; the host mostly
    # waits), so there the measure is wall time.
    overhead_wall = overheads(times)
    on_cpu = jax.default_backend() == "cpu"
    overhead = overheads(cpu) if on_cpu else overhead_wall
    basis = "process CPU seconds (all threads)" if on_cpu else "wall seconds (an accelerator backend)"
    return {
        "batch": batch,
        "steps": steps,
        "repeats": repeats,
        "field": f"SIREN {layers}x{width} (random init)",
        "every_default": progress.default_every(steps),
        "median_s": median,
        "best_s": {n: float(np.min(t)) for n, t in times.items()},
        "times_s": times,
        "median_cpu_s": median_cpu,
        "cpu_s": cpu,
        "first_call_s": compile_s,
        "overhead": overhead,
        "overhead_wall": overhead_wall,
        "overhead_basis": basis,
        "overhead_measure": f"median over interleaved rounds (order rotated) of {basis} per call, "
        "variant / baseline in the same round - 1",
        "overhead_of_medians": {v: median_cpu[v] / median_cpu[b] - 1.0 for v, b in pairs.items()},
        "max_abs_difference": same,
        "same_trajectories": all(v <= SAME_TRAJECTORY_ATOL for v in same.values()),
        "within_target": overhead["progress"] <= TARGET_OVERHEAD and overhead["rollout_progress"] <= TARGET_OVERHEAD,
        "target_overhead": TARGET_OVERHEAD,
        "callbacks_seen": calls[0],
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="CPU-sized: 64 starts x 300 steps")
    parser.add_argument("--batch", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--layers", type=int, default=3)
    parser.add_argument("--machine", default="", help="where this runs, e.g. '2-core dev machine, shared, contended'")
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = parser.parse_args(argv)
    batch = args.batch or (64 if args.quick else 4096)
    steps = args.steps or (300 if args.quick else 1000)
    repeats = args.repeats or (7 if args.quick else 10)
    result = run(batch, steps, repeats, args.width, args.layers)
    payload = {
        "benchmark": "progress inside a compiled rollout-sized scan",
        "mode": "quick" if args.quick else "full",
        "machine": args.machine,
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "commit": git_commit(),
        "environment": environment(),
        **result,
    }
    if args.out is not None:
        atomic_write_json(args.out, payload)
    o = result["overhead"]
    print(
        f"{batch} starts x {steps} steps, median of {repeats}: plain {result['median_s']['plain']:.3f} s wall, "
        f"{result['median_cpu_s']['plain']:.3f} s CPU; overheads ({result['overhead_basis']}): "
        f"progress every {result['every_default']} steps {o['progress'] * 100:+.1f} %, every step "
        f"{o['progress_every_step'] * 100:+.1f} %, sweep chunks vs rollout {o['sweep_chunks'] * 100:+.1f} %, "
        f"rollout(progress_fn=) vs rollout {o['rollout_progress'] * 100:+.1f} % "
        f"(target <= {TARGET_OVERHEAD * 100:.0f} %; same trajectories: {result['same_trajectories']})"
    )
    return payload


if __name__ == "__main__":
    main()
