"""Scaling over devices: sharded rollouts/s and a policy sweep's wall time on 1, 2, ... n devices.

Each measurement runs the library's sharded path (``vger_jax.parallel``) on a sub-mesh of the
first k devices: task-space ``rollout(..., mesh=mesh)`` over the paper's SIREN (3 sine layers
x 256, omega0 = 25, random reference initialisation; speed does not depend on the weights'
values), optionally ``arm_rollout(..., mesh=mesh)`` (the arm's default kinematics, "chain";
recorded per row), and a policy sweep
(``vger_jax.sweep.policy``'s per-configuration evaluation, vmapped over configurations and
``batch_map``-ed over the mesh). Inputs are placed on the mesh before timing (``shard_batch``),
compiles are excluded (one warm-up call), best and median of the repeats are kept. Speedup at
k devices = time on 1 device (a mesh of one, the same code) / time on k; efficiency = speedup / k.
The unsharded ``mesh=None`` rollout is timed too, as the baseline the mesh of one must match.

    python experiments/bench_sharding.py --out results/bench_sharding_gpu.json        # every GPU of this host
    python experiments/bench_sharding.py --quick --host-devices 4 --arm-model planar3 \\
        --out results/bench_sharding_cpu_smoke.json                                   # CPU smoke (forced host devices)

Several hosts: start the same command on every host with ``--coordinator-address HOST0:PORT
--num-processes N --process-id I`` (I = 0 .. N-1; HOST0 runs process 0). Only the mesh of all
devices of all processes is measured then (a sub-mesh would leave processes idle); process 0
writes the JSON.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
from pathlib import Path


def _flag_value(argv: list[str], name: str) -> str | None:
    """A flag that must act before jax starts is read from argv here, before the import."""
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(name + "="):
            return arg.split("=", 1)[1]
    return None


_EXTRA = [f for f in (_flag_value(sys.argv[1:], "--xla-flags"),) if f]
_HOST_DEVICES = _flag_value(sys.argv[1:], "--host-devices")
if _HOST_DEVICES:
    _EXTRA.append(f"--xla_force_host_platform_device_count={int(_HOST_DEVICES)}")
if _EXTRA:
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", "")] + _EXTRA).strip()

import vger_jax  # noqa: E402,F401  (sets the project's XLA flags before jax starts)

# isort: split

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import time_calls  # noqa: E402
from vger_jax.parallel import make_mesh, pad_batch, shard_batch, to_host  # noqa: E402
from vger_jax.policy import PolicyConfig, make_policy, rollout  # noqa: E402
from vger_jax.storage import atomic_write_json  # noqa: E402
from vger_jax.udf import init_udf  # noqa: E402

TARGET_BATCH = 2**18  # issue 9: >= 1.8x on 2 GPUs for batch >= 2^18
TARGET_SPEEDUP_2 = 1.8


def paper_siren(seed: int = 0):
    field = init_udf(jax.random.key(seed))  # paper defaults: 3 sine layers, width 256, omega0 25
    c = field.config
    return field, f"vger_jax.udf.UDF (SIREN {c.hidden_layers}x{c.width}, omega0 {c.omega0}, random init)"


def _placed(tree, mesh):
    """Padded to the mesh and sharded (host data the same on every process)."""
    padded, _ = pad_batch(tree, mesh.devices.size)
    return shard_batch(padded, mesh)


def _add_scaling(rows: list[dict], key: str, per_s: str) -> None:
    """Speedup and efficiency against the 1-device row with the same ``key`` value."""
    base = {r[key]: r for r in rows if r["devices"] == 1 and r.get("path", "mesh") == "mesh"}
    for r in rows:
        b = base.get(r[key])
        r["speedup_vs_1_device"] = None if b is None else r[per_s] / b[per_s]
        r["efficiency"] = None if b is None else r["speedup_vs_1_device"] / r["devices"]


def _print(label: str, r: dict, per_s: str) -> None:
    s = (
        ""
        if r.get("speedup_vs_1_device") is None
        else f"  speedup {r['speedup_vs_1_device']:.2f}x, efficiency {r['efficiency']:.2f}"
    )
    print(
        f"  {label}: {r['devices']} device(s) {r.get('path', 'mesh'):9s} batch {r.get('batch', r.get('configurations'))}: "
        f"{r[per_s]:.4g} {per_s} (best {r['best_s']:.4f} s, first call {r['first_call_s']:.1f} s){s}",
        flush=True,
    )


def bench_rollouts(policy, counts, batches, *, steps, repeats, dt) -> list[dict]:
    rows = []
    for batch in batches:
        starts_host = np.random.default_rng(batch).uniform(-1.0, 1.0, (batch, 3)).astype(np.float32)
        for k in counts:
            mesh = make_mesh(jax.devices()[:k])
            starts = _placed(starts_host, mesh)
            run = lambda: rollout(policy, starts, steps=steps, dt=dt, goal_tolerance=0.0, mesh=mesh).trajectories
            first, best, median = time_calls(run, repeats)
            rows.append(
                {
                    "devices": k,
                    "path": "mesh",
                    "batch": batch,
                    "steps": steps,
                    "first_call_s": first,
                    "best_s": best,
                    "median_s": median,
                    "rollouts_per_s": batch / best,
                    "rollouts_per_s_median": batch / median,
                    "state_steps_per_s": batch * steps / best,
                }
            )
        if jax.process_count() == 1:  # the unsharded baseline (one device, mesh=None)
            starts = jax.device_put(starts_host, jax.devices()[0])
            run = lambda: rollout(policy, starts, steps=steps, dt=dt, goal_tolerance=0.0).trajectories
            first, best, median = time_calls(run, repeats)
            rows.append(
                {
                    "devices": 1,
                    "path": "mesh=None",
                    "batch": batch,
                    "steps": steps,
                    "first_call_s": first,
                    "best_s": best,
                    "median_s": median,
                    "rollouts_per_s": batch / best,
                    "rollouts_per_s_median": batch / median,
                    "state_steps_per_s": batch * steps / best,
                }
            )
    _add_scaling(rows, "batch", "rollouts_per_s")
    for r in rows:
        _print("rollout", r, "rollouts_per_s")
    return rows


def bench_arm(model: str, field, counts, batches, *, steps, repeats, dt) -> list[dict]:
    from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller

    arm = load_arm(model)
    goal = jnp.asarray([0.4, 0.2, 0.4] if model == "panda" else [0.55, -0.25, 0.0], jnp.float32)
    controller = make_controller(make_policy(field, goal, config=PolicyConfig(gain=2.0, max_speed=0.5)), ArmConfig())
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    rows = []
    for batch in batches:
        rng = np.random.default_rng(batch)
        q_host = rng.uniform(
            lower + 0.05 * (upper - lower), upper - 0.05 * (upper - lower), (batch, arm.n_joints)
        ).astype(np.float32)
        for k in counts:
            mesh = make_mesh(jax.devices()[:k])
            q0 = _placed(q_host, mesh)
            run = lambda: arm_rollout(arm, controller, q0, steps=steps, dt=dt, record_spheres=False, mesh=mesh).joints
            first, best, median = time_calls(run, repeats)
            rows.append(
                {
                    "devices": k,
                    "path": "mesh",
                    "model": model,
                    "kinematics": arm.kinematics,
                    "batch": batch,
                    "steps": steps,
                    "first_call_s": first,
                    "best_s": best,
                    "median_s": median,
                    "rollouts_per_s": batch / best,
                    "arm_steps_per_s": batch * steps / best,
                }
            )
    _add_scaling(rows, "batch", "rollouts_per_s")
    for r in rows:
        _print(f"arm {model}", r, "rollouts_per_s")
    return rows


def bench_sweep(field, counts, *, configurations, starts_per_config, steps, repeats) -> dict:
    """A policy sweep of ``configurations`` gain settings (k, beta, gain, max_speed, dt drawn
    around the paper's defaults), each rolled out from ``starts_per_config`` starts; the
    configuration axis is sharded."""
    try:
        from vger_jax.sweep.policy import PolicyHyper, PolicySweepInputs, make_policy_evaluation
    except ImportError as err:
        return {"available": False, "reason": f"vger_jax.sweep.policy not importable: {err}"}
    from vger_jax.parallel import batch_map

    rng = np.random.default_rng(7)
    c, s = configurations, starts_per_config
    f32 = lambda a: np.asarray(a, np.float32)
    hyper = PolicyHyper(
        k=f32(rng.uniform(10, 40, c)),
        beta=f32(rng.uniform(50, 200, c)),
        eps=f32(np.full(c, 1e-8)),
        gain=f32(rng.uniform(0.5, 2.0, c)),
        max_speed=f32(rng.uniform(0.5, 1.5, c)),
        dt=f32(rng.uniform(0.005, 0.02, c)),
        goal_tolerance=f32(np.full(c, 0.02)),
        robot_radius=f32(np.full(c, 0.02)),
    )
    starts = f32(rng.uniform(-1.0, 1.0, (c, s, 3)))
    goals = np.repeat(f32(rng.uniform(-0.5, 0.5, (c, 1, 3))), s, axis=1)
    inputs = PolicySweepInputs(hyper, starts, goals)
    evaluate = jax.vmap(
        make_policy_evaluation(steps, "euler"), in_axes=(None, 0)
    )  # one function object: one cache entry per mesh
    rows, metrics = [], {}
    for k in counts:
        mesh = make_mesh(jax.devices()[:k])
        placed = _placed(inputs, mesh)
        run = lambda: batch_map(evaluate, field, placed, mesh=mesh, in_axes=(None, 0))
        first, best, median = time_calls(run, repeats)
        metrics[k] = {m: v[:c] for m, v in to_host(run()).items()}
        rows.append(
            {
                "devices": k,
                "configurations": c,
                "starts_per_configuration": s,
                "steps": steps,
                "first_call_s": first,
                "best_s": best,
                "median_s": median,
                "configurations_per_s": c / best,
                "wall_s": best,
            }
        )
    _add_scaling(rows, "configurations", "configurations_per_s")
    for r in rows:
        _print("sweep", r, "configurations_per_s")
    k0 = counts[0]
    agreement = {
        k: max(
            float(
                np.max(
                    np.abs(np.asarray(metrics[k][m], np.float64) - np.asarray(metrics[k0][m], np.float64)), initial=0.0
                )
            )
            for m in metrics[k0]
        )
        for k in counts
    }
    return {
        "available": True,
        "evaluation": "vger_jax.sweep.policy.make_policy_evaluation (Euler), vmapped over configurations",
        "rows": rows,
        "max_metric_difference_vs_first_mesh": agreement,
    }


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in (
        "jax",
        "jaxlib",
        "flax",
        "optax",
        "numpy",
        "mujoco",
        "mujoco-mjx",
        "jax-cuda12-plugin",
        "jax-cuda13-plugin",
    ):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out


def _targets(rows: list[dict]) -> dict:
    at_2 = [r for r in rows if r["devices"] == 2 and r.get("path") == "mesh" and r["batch"] >= TARGET_BATCH]
    if not at_2:
        return {
            "speedup_2_devices_batch_ge_2^18": None,
            "met": None,
            "note": "not measured: needs 2 devices and a batch >= 2^18",
        }
    worst = min(r["speedup_vs_1_device"] for r in at_2)
    return {
        "speedup_2_devices_batch_ge_2^18": worst,
        "target": TARGET_SPEEDUP_2,
        "met": bool(worst >= TARGET_SPEEDUP_2),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="JSON output path")
    parser.add_argument(
        "--quick", action="store_true", help="small run (CPU smoke): small batches, few steps and repeats"
    )
    parser.add_argument(
        "--device-counts",
        type=int,
        nargs="+",
        default=None,
        help="mesh sizes (default 1, 2, 4, ... and all local devices)",
    )
    parser.add_argument(
        "--batches",
        type=int,
        nargs="+",
        default=None,
        help="rollout batch sizes (default 2^12 2^14 2^16 2^18; --quick 2^8 2^10)",
    )
    parser.add_argument("--steps", type=int, default=None, help="rollout steps (default 200; --quick 20)")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per row (default 5; --quick 2)")
    parser.add_argument("--arm-model", default="panda", help="shipped arm model for the arm rows, or 'none'")
    parser.add_argument("--arm-batches", type=int, nargs="+", default=None, help="(default 4096 16384; --quick 16)")
    parser.add_argument("--arm-steps", type=int, default=None, help="(default 100; --quick 10)")
    parser.add_argument("--sweep-configurations", type=int, default=None, help="(default 256; --quick 8)")
    parser.add_argument(
        "--sweep-starts", type=int, default=None, help="starts per configuration (default 256; --quick 8)"
    )
    parser.add_argument("--skip-sweep", action="store_true")
    parser.add_argument(
        "--host-devices",
        type=int,
        default=None,
        help="force this many CPU host devices (XLA flag, read before jax starts; CPU only)",
    )
    parser.add_argument("--xla-flags", default=None, help="extra XLA_FLAGS appended before jax starts")
    parser.add_argument(
        "--matmul-precision",
        default=None,
        choices=["default", "high", "highest"],
        help="jax_default_matmul_precision (GPUs run float32 matmuls as TF32 under 'default')",
    )
    parser.add_argument("--coordinator-address", default=None, help="several hosts: HOST0:PORT of process 0")
    parser.add_argument("--num-processes", type=int, default=None, help="several hosts: number of processes")
    parser.add_argument("--process-id", type=int, default=None, help="several hosts: this process's index")
    args = parser.parse_args(argv)
    multi = [args.coordinator_address, args.num_processes, args.process_id]
    if any(v is not None for v in multi):
        if any(v is None for v in multi):
            parser.error("--coordinator-address, --num-processes and --process-id go together")
        jax.distributed.initialize(
            coordinator_address=args.coordinator_address, num_processes=args.num_processes, process_id=args.process_id
        )
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)

    n = jax.device_count()
    if jax.process_count() > 1:
        counts = [n]
    else:
        counts = args.device_counts or sorted({2**i for i in range(n.bit_length()) if 2**i <= n} | {n})
    bad = [k for k in counts if not 1 <= k <= n]
    if bad:
        parser.error(f"--device-counts {bad}: this process sees {n} device(s)")
    q = args.quick
    batches = args.batches or ([2**8, 2**10] if q else [2**12, 2**14, 2**16, 2**18])
    steps = args.steps or (20 if q else 200)
    repeats = args.repeats or (2 if q else 5)
    field, field_description = paper_siren()
    policy = make_policy(field, jnp.array([0.5, 0.5, 0.5]), config=PolicyConfig())
    on_cpu = jax.default_backend() == "cpu"
    load_before = os.getloadavg()
    print(
        f"devices: {n} x {jax.devices()[0].device_kind} ({jax.process_count()} process(es)); mesh sizes {counts}; "
        f"field: {field_description}",
        flush=True,
    )

    rollout_rows = bench_rollouts(policy, counts, batches, steps=steps, repeats=repeats, dt=0.01)
    arm_rows = None
    if args.arm_model.lower() != "none":
        arm_rows = bench_arm(
            args.arm_model,
            field,
            counts,
            args.arm_batches or ([16] if q else [4096, 16384]),
            steps=args.arm_steps or (10 if q else 100),
            repeats=repeats,
            dt=0.01,
        )
    sweep = (
        {"available": False, "reason": "--skip-sweep"}
        if args.skip_sweep
        else bench_sweep(
            field,
            counts,
            configurations=args.sweep_configurations or (8 if q else 256),
            starts_per_config=args.sweep_starts or (8 if q else 256),
            steps=steps,
            repeats=repeats,
        )
    )
    if not sweep.get("available"):
        print(f"  sweep: not available ({sweep['reason']})", flush=True)

    report = {
        "benchmark": "sharding scaling (vger_jax.parallel)",
        "quick": q,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "processor": platform.machine(), "cpu_count": os.cpu_count()},
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "devices": [str(d) for d in jax.devices()],
        "process_count": jax.process_count(),
        "versions": _versions(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "matmul_precision": args.matmul_precision or "default",
        "field": field_description,
        "policy": "MetricPolicy (PolicyConfig defaults) over the goal attractor, float32, Euler, goal_tolerance 0",
        "warning": (
            f"CPU host devices forced by XLA flag share {os.cpu_count()} CPU cores: a smoke test of the sharded "
            "code path, not a scaling result"
        )
        if on_cpu and n > 1
        else None,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "rollout": rollout_rows,
        "arm": arm_rows,
        "sweep": sweep,
        "target_issue_9": _targets(rollout_rows),
    }
    if jax.process_index() == 0:
        atomic_write_json(args.out, report)
        print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
