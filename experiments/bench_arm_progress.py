"""Overhead of progress reports inside the compiled arm rollout (``arm_rollout(progress_fn=...)``).

Times the same jitted rollout without ``progress_fn``, with one report at the end (the
structural cost: a ``lax.cond`` in every step) and with reports every ``progress_every``
steps (a host function that only counts its calls), in rotation call by call so that load
from other processes hits all alike; reports the median over rounds of the ratio to the run
without, minus one, in wall time and in process CPU time.
The cases: planar3 with an analytic sphere field (the cheapest control step, so the largest
relative overhead) and the Panda with the paper's SIREN (3 x 256, random init), at batch 1
and a larger batch, ``steps`` steps, reports every ``progress_every`` steps (0: the default,
steps // PROGRESS_REPORTS = 20 reports). Writes JSON to --out.

    python experiments/bench_arm_progress.py --quick --out results/bench_arm_progress_cpu_quick.json
"""

from __future__ import annotations

import vger_jax  # noqa: F401  (sets the XLA flags before jax starts)

# isort: split

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller  # noqa: E402
from vger_jax.arm.rollout import PROGRESS_REPORTS  # noqa: E402
from vger_jax.policy import PolicyConfig, make_policy, sphere  # noqa: E402
from vger_jax.storage import atomic_write_json  # noqa: E402


def _field(kind: str):
    if kind == "sphere":
        return sphere([0.3, 0.45, 0.2], 0.08), "analytic sphere"
    from vger_jax.udf import init_udf

    field = init_udf(jax.random.key(0))
    return field, f"SIREN {field.config.hidden_layers}x{field.config.width} (random init)"


def overhead(
    model: str, field_kind: str, batch: int, *, steps: int, progress_every: int, pairs: int, dt: float = 0.01
) -> dict:
    """Three programs, timed in rotation: no progress_fn; progress with one report at the end
    (progress_every=steps: the cond in every step, one host call, i.e. the structural cost);
    progress every ``progress_every`` steps (0: the default). Wall and process CPU time."""
    arm = load_arm(model)
    field, field_name = _field(field_kind)
    goal = jnp.asarray([0.4, 0.3, 0.3] if model != "planar3" else [0.5, -0.2, 0.0], jnp.float32)
    controller = make_controller(
        make_policy(field, goal, config=PolicyConfig(gain=2.0, max_speed=0.5)), ArmConfig(avoidance="whole_arm")
    )
    rng = np.random.default_rng(0)
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    q0 = jnp.asarray(
        rng.uniform(lower + 0.1 * (upper - lower), upper - 0.1 * (upper - lower), (batch, arm.n_joints)), jnp.float32
    )
    calls = [0]

    def count(step, total):
        calls[0] += 1

    def runner(every):
        if every is None:
            return lambda: jax.block_until_ready(
                arm_rollout(arm, controller, q0, steps=steps, dt=dt, record_spheres=False)
            )
        return lambda: arm_rollout(
            arm, controller, q0, steps=steps, dt=dt, record_spheres=False, progress_fn=count, progress_every=every
        )

    configs = {"without": runner(None), "one_report": runner(steps), "with": runner(progress_every)}
    first = {}
    for name, fn in configs.items():
        t0 = time.perf_counter()
        fn()
        first[name] = time.perf_counter() - t0
    calls[0] = 0
    wall = {name: [] for name in configs}
    cpu = {name: [] for name in configs}
    names = list(configs)
    for i in range(pairs):
        for name in names[i % 3 :] + names[: i % 3]:  # rotate the order: load drift favours none
            w0, c0 = time.perf_counter(), time.process_time()
            configs[name]()
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
    row = {
        "model": model,
        "field": field_name,
        "batch": batch,
        "steps": steps,
        "progress_every": progress_every or max(1, steps // PROGRESS_REPORTS),
        "reports_per_call": (calls[0] - pairs) // pairs,
        "rounds": pairs,
        "first_call_s": first,
    }
    for label, times in (("wall", wall), ("cpu", cpu)):
        base = np.asarray(times["without"])
        row[f"{label}_median_s"] = {name: float(np.median(t)) for name, t in times.items()}
        for name in ("one_report", "with"):
            ratios = np.asarray(times[name]) / base
            row[f"{label}_overhead_{name}"] = float(np.median(ratios) - 1.0)
    return row


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--quick", action="store_true", help="planar3 only, fewer pairs")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--progress-every", type=int, default=0)
    parser.add_argument("--pairs", type=int, default=None)
    parser.add_argument(
        "--cases",
        default=None,
        help="model:field:batch,... (default: planar3:sphere:1,planar3:sphere:64 and, "
        "without --quick, panda:siren:1,panda:siren:16)",
    )
    parser.add_argument("--machine", default="", help="where this runs, e.g. '2-core dev machine, shared, contended'")
    args = parser.parse_args(argv)
    pairs = args.pairs or (6 if args.quick else 15)
    cases = [("planar3", "sphere", 1), ("planar3", "sphere", 64)]
    if not args.quick:
        cases += [("panda", "siren", 1), ("panda", "siren", 16)]
    if args.cases:
        cases = [(m, f, int(b)) for m, f, b in (c.split(":") for c in args.cases.split(","))]
    rows = [overhead(m, f, b, steps=args.steps, progress_every=args.progress_every, pairs=pairs) for m, f, b in cases]
    result = {
        "benchmark": "arm_rollout progress_fn overhead",
        "rows": rows,
        "device": str(jax.devices()[0]),
        "host": platform.node(),
        "machine": args.machine,
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "argv": sys.argv if argv is None else ["experiments/bench_arm_progress.py", *argv],
        "jax": jax.__version__,
        "note": (
            "median over rounds of (time with / time without) - 1; wall and process CPU time. On a shared "
            "machine wall time is noisy; CPU time counts the work the reports add"
        ),
    }
    atomic_write_json(args.out, result)
    for r in rows:
        print(
            f"{r['model']:8s} {r['field']:28s} batch {r['batch']:3d}: without {r['wall_median_s']['without'] * 1e3:8.1f} ms; "
            f"{r['reports_per_call']} reports: wall {100 * r['wall_overhead_with']:+.2f}%, cpu "
            f"{100 * r['cpu_overhead_with']:+.2f}%; one report: wall {100 * r['wall_overhead_one_report']:+.2f}%, "
            f"cpu {100 * r['cpu_overhead_one_report']:+.2f}%"
        )
    return result


if __name__ == "__main__":
    main()
