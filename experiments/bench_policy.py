"""Policy speed: state-steps per second of batched rollouts, and single-state step latency.

The field is the paper's SIREN (3 sine layers x 256, omega0 = 25) with random reference
initialisation (speed does not depend on the weights' values), as a ``vger_jax.udf.UDF``
when that stage imports, else an equivalent SIREN defined here. Runs on whatever device
jax sees. Writes JSON to --out.

    python experiments/bench_policy.py --quick --out results/bench_policy_cpu.json

Numbers: ``state_steps_per_s`` = batch * steps / wall time of one jitted rollout (compile
excluded; best of the repeats, median also kept); ``state_steps_per_cpu_s`` divides by the
process's CPU time instead (all threads), a check on contention from other processes. Latency: one jitted step dispatched from
Python and waited for (policy passed as an argument, or closed over), and one step inside a
``lax.scan`` (a single-state rollout's time / steps).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time


def _extra_xla_flags(argv: list[str]) -> str | None:
    """--xla-flags "..." must reach XLA_FLAGS before jax starts, so it is read here."""
    for i, arg in enumerate(argv):
        if arg == "--xla-flags" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--xla-flags="):
            return arg.split("=", 1)[1]
    return None


_EXTRA = _extra_xla_flags(sys.argv[1:])
if _EXTRA:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _EXTRA).strip()

import vger_jax  # noqa: E402,F401  (sets the project's XLA flags before jax starts)

# isort: split

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from vger_jax.policy import PolicyConfig, integrate_step, make_policy, make_step_function, rollout  # noqa: E402
from vger_jax.storage import atomic_write_json  # noqa: E402
from vger_jax.udf import init_udf  # noqa: E402


def paper_siren(seed: int = 0):
    """(field, description) for the paper's SIREN with random reference initialisation."""
    field = init_udf(jax.random.key(seed))  # paper defaults: 3 sine layers, width 256, omega0 25
    c = field.config
    return field, f"vger_jax.udf.UDF (SIREN {c.hidden_layers}x{c.width}, omega0 {c.omega0}, random init)"


def _time(fn, repeats: int, with_cpu: bool = False):
    """(best, median) wall seconds of fn() after one warm-up call; with ``with_cpu`` also
    the process CPU seconds of the best call (all threads), which other processes on a
    shared machine inflate much less than the wall time."""
    jax.block_until_ready(fn())
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    best = int(np.argmin(times))
    if with_cpu:
        return times[best], float(np.median(times)), cpu[best]
    return times[best], float(np.median(times))


def throughput(policy, batches, integrators, *, work: float, max_steps: int, repeats: int, dt: float) -> list[dict]:
    rows = []
    key = jax.random.key(1)
    for integrator in integrators:
        for batch in batches:
            steps = int(min(max_steps, max(10, work // batch)))
            starts = jax.random.uniform(key, (batch, 3), minval=-1.0, maxval=1.0)
            best, median, cpu = _time(
                lambda: (
                    rollout(policy, starts, steps=steps, dt=dt, integrator=integrator, goal_tolerance=0.0).trajectories
                ),
                repeats,
                with_cpu=True,
            )
            row = {
                "integrator": integrator,
                "batch": batch,
                "steps": steps,
                "best_s": best,
                "median_s": median,
                "state_steps_per_s": batch * steps / best,
                "state_steps_per_s_median": batch * steps / median,
                "process_cpu_s": cpu,
                "state_steps_per_cpu_s": batch * steps / max(cpu, 1e-9),
                "field_evals_per_step": 1 if integrator == "euler" else 4,
            }
            rows.append(row)
            print(
                f"  {integrator:5s} batch {batch:6d} x {steps:5d} steps: {row['state_steps_per_s'] / 1e6:8.3f} M state-steps/s "
                f"(median {row['state_steps_per_s_median'] / 1e6:.3f}; {row['state_steps_per_cpu_s'] / 1e6:.3f} per CPU-s)",
                flush=True,
            )
    return rows


def latency(policy, *, dt: float, scan_steps: int, dispatches: int) -> dict:
    x = jnp.array([0.1, -0.2, 0.3], jnp.float32)
    result = {}
    for integrator in ("euler", "rk4"):
        passed = jax.jit(integrate_step, static_argnums=3)
        closed = make_step_function(policy, dt=dt, integrator=integrator)
        for name, call in (
            ("policy_argument", lambda y: passed(policy, y, dt, integrator)[0]),
            ("closed_over", lambda y: closed(y)[0]),
        ):
            jax.block_until_ready(call(x))  # compile
            times = []
            for _ in range(dispatches):
                t0 = time.perf_counter()
                jax.block_until_ready(call(x))
                times.append(time.perf_counter() - t0)
            result[f"dispatched_{name}_{integrator}_us"] = {
                "median": 1e6 * float(np.median(times)),
                "best": 1e6 * float(np.min(times)),
            }
        best, median = _time(
            lambda: rollout(policy, x, steps=scan_steps, dt=dt, integrator=integrator, goal_tolerance=0.0).trajectories,
            5,
        )
        result[f"in_scan_{integrator}_us"] = {
            "best": 1e6 * best / scan_steps,
            "median": 1e6 * median / scan_steps,
            "steps": scan_steps,
        }
    for k, v in result.items():
        print(f"  {k}: best {v['best']:.2f} us, median {v['median']:.2f} us", flush=True)
    return result


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="JSON output path")
    parser.add_argument("--quick", action="store_true", help="small run: batches 1..4096, fewer steps and repeats")
    parser.add_argument("--integrators", nargs="+", default=["euler", "rk4"], choices=["euler", "rk4"])
    parser.add_argument("--max-batch", type=int, default=None, help="largest batch (default 4096 quick, 65536 full)")
    parser.add_argument(
        "--field",
        default="library",
        choices=["library", "fused"],
        help="fused: the SIREN behind vger_jax.udf.siren_grad's explicit value-and-gradient pass",
    )
    parser.add_argument("--skip-latency", action="store_true")
    parser.add_argument(
        "--xla-flags",
        default=None,
        help="extra XLA_FLAGS appended before jax starts, e.g. --xla_cpu_prefer_vector_width=512",
    )
    parser.add_argument(
        "--matmul-precision",
        default=None,
        choices=["default", "high", "highest"],
        help="jax_default_matmul_precision (GPUs run float32 matmuls as TF32 under 'default')",
    )
    args = parser.parse_args(argv)
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)

    field, field_description = paper_siren()
    if args.field == "fused":
        from vger_jax.udf.siren_grad import fused_udf

        field, field_description = fused_udf(field), field_description + ", fused value-and-gradient pass"
    policy = make_policy(field, jnp.array([0.5, 0.5, 0.5]), config=PolicyConfig())
    max_batch = args.max_batch or (4096 if args.quick else 65536)
    batches = [4**i for i in range(0, 9) if 4**i <= max_batch]
    on_cpu = jax.default_backend() == "cpu"
    work = (2e5 if args.quick else 1e6) if on_cpu else (2e7 if args.quick else 2e8)
    load_before = os.getloadavg()
    print(f"device: {jax.devices()[0]}  field: {field_description}", flush=True)
    print("throughput:", flush=True)
    rows = throughput(
        policy,
        batches,
        args.integrators,
        work=work,
        max_steps=2000 if args.quick else 10000,
        repeats=2 if args.quick else 3,
        dt=0.01,
    )
    lat = None
    if not args.skip_latency:
        print("single-state latency:", flush=True)
        lat = latency(policy, dt=0.01, scan_steps=2000 if args.quick else 20000, dispatches=300 if args.quick else 3000)
    report = {
        "benchmark": "policy rollout speed",
        "quick": args.quick,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "jax_version": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "matmul_precision": args.matmul_precision or "default",
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "field": field_description,
        "policy": "MetricPolicy(k=20, beta=100, eps=1e-8) over GoalAttractor(gain 1, max_speed 1), float32",
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "throughput": rows,
        "latency": lat,
    }
    atomic_write_json(args.out, report)
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
