"""Arm speed: arm-steps per second of batched joint-space rollouts, and compile time.

One arm-step is everything a control step does for one configuration: forward kinematics
with the Jacobians of the end effector and every link sphere (the arm's ``kinematics``:
``--kinematics chain``, the default, or ``mjx``; recorded in the JSON), the distance field
and its gradient at all of them (the paper's SIREN: 3 sine layers x 256, omega0 = 25, random
reference initialisation; speed does not depend on the weights' values), the weighted
least-squares solves (whole-arm avoidance with its gate re-solves and joint-saturation
passes, or end-effector only), the limits and the integration. Runs on whatever device jax
sees. Writes JSON to --out.

    python experiments/bench_arm.py --quick --out results/bench_arm_cpu_quick.json

Numbers: ``arm_steps_per_s`` = batch * steps / wall time of one jitted ``arm_rollout``
(compile excluded; best of the repeats, median also kept); ``first_call_s`` is the first
call of that shape (compile + one run); ``compile_s`` = first_call_s - median run time.
``breakdown`` times the parts separately at one batch size.
"""

from __future__ import annotations

import vger_jax  # noqa: F401  (sets the XLA flags before jax starts)

# isort: split

import argparse
import os
import platform
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import time_calls  # noqa: E402
from vger_jax.arm import (
    KINEMATICS_METHODS,
    ArmConfig,
    arm_rollout,
    forward_kinematics,
    joint_velocity,
    load_arm,
    make_controller,
)
from vger_jax.policy import PolicyConfig, distance_and_gradient, make_policy
from vger_jax.storage import atomic_write_json
from vger_jax.udf import UDF, init_udf


def paper_siren(seed: int = 0) -> tuple[UDF, str]:
    """The paper's SIREN (Table A1) with random reference initialisation, as a UDF field."""
    field = init_udf(jax.random.key(seed))
    config = field.config
    return field, f"vger_jax.udf.UDF (SIREN {config.hidden_layers}x{config.width}, omega0 {config.omega0}, random init)"


def _starts(arm, batch: int, seed: int = 0) -> jax.Array:
    rng = np.random.default_rng(seed)
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    return jnp.asarray(
        rng.uniform(lower + 0.05 * (upper - lower), upper - 0.05 * (upper - lower), (batch, arm.n_joints)), jnp.float32
    )


def throughput(arm, policy, batches, modes, *, work: float, max_steps: int, repeats: int, dt: float) -> list[dict]:
    rows = []
    for mode in modes:
        controller = make_controller(policy, ArmConfig(avoidance=mode))
        for batch in batches:
            steps = int(min(max_steps, max(4, work // batch)))
            q0 = _starts(arm, batch)
            run = lambda: arm_rollout(arm, controller, q0, steps=steps, dt=dt, record_spheres=False).joints
            first, best, median = time_calls(run, repeats)
            row = {
                "avoidance": mode,
                "batch": batch,
                "steps": steps,
                "first_call_s": first,
                "compile_s": max(first - median, 0.0),
                "best_s": best,
                "median_s": median,
                "arm_steps_per_s": batch * steps / best,
                "arm_steps_per_s_median": batch * steps / median,
            }
            rows.append(row)
            print(
                f"  {mode:9s} batch {batch:6d} x {steps:5d} steps: {row['arm_steps_per_s']:12.0f} arm-steps/s "
                f"(median {row['arm_steps_per_s_median']:.0f}; first call {first:.1f} s)",
                flush=True,
            )
    return rows


def breakdown(arm, policy, batch: int, repeats: int) -> dict:
    """Wall time per configuration of the parts of one step at ``batch`` configurations."""
    q = _starts(arm, batch, seed=1)
    kinematics = jax.jit(forward_kinematics)
    kin = kinematics(arm, q)
    points = jnp.concatenate([kin.sphere_positions, kin.ee_position[:, None]], 1)  # (batch, S + 1, 3)
    parts = {
        "kinematics_and_jacobians": (kinematics, (arm, q)),
        "field_value_and_gradient_at_all_spheres": (
            jax.jit(lambda f, x: distance_and_gradient(f, x)),
            (policy.field, points),
        ),
    }
    for mode in ("ee", "whole_arm"):
        controller = make_controller(policy, ArmConfig(avoidance=mode))
        step = jax.jit(jax.vmap(lambda c, q: joint_velocity(arm, c, q, jnp.float32(0.01)).qdot, in_axes=(None, 0)))
        parts[f"full_control_step_{mode}"] = (step, (controller, q))
    out = {"batch": batch}
    for name, (fn, args) in parts.items():
        first, best, median = time_calls(lambda: fn(*args), repeats)
        out[name] = {
            "us_per_config_best": 1e6 * best / batch,
            "us_per_config_median": 1e6 * median / batch,
            "first_call_s": first,
        }
        print(f"  {name}: {1e6 * best / batch:.2f} us/config (first call {first:.1f} s)", flush=True)
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="JSON output path")
    parser.add_argument(
        "--quick", action="store_true", help="small run: fewer steps and repeats, batches up to 1024 on a CPU"
    )
    parser.add_argument("--model", default="panda", help="shipped arm model (panda: 7 joints, 16 link spheres)")
    parser.add_argument("--modes", nargs="+", default=["whole_arm", "ee"], choices=["whole_arm", "ee"])
    parser.add_argument(
        "--kinematics",
        default=None,
        choices=KINEMATICS_METHODS,
        help="the arm's forward kinematics (default: load_arm's, chain where the model allows it)",
    )
    parser.add_argument(
        "--max-batch", type=int, default=None, help="largest batch (default 16384; 1024 with --quick on a CPU)"
    )
    parser.add_argument(
        "--field",
        default="library",
        choices=["library", "fused"],
        help="fused: the SIREN behind vger_jax.udf.siren_grad's explicit value-and-gradient pass",
    )
    parser.add_argument("--breakdown-batch", type=int, default=None, help="batch of the per-part timing (default 256)")
    parser.add_argument(
        "--matmul-precision",
        default=None,
        choices=["default", "high", "highest"],
        help="jax_default_matmul_precision (GPUs run float32 matmuls as TF32 under 'default')",
    )
    args = parser.parse_args(argv)
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)

    on_cpu = jax.default_backend() == "cpu"
    arm = load_arm(args.model, kinematics=args.kinematics)
    field, field_description = paper_siren()
    if args.field == "fused":
        from vger_jax.udf.siren_grad import fused_udf

        field, field_description = fused_udf(field), field_description + ", fused value-and-gradient pass"
    policy = make_policy(field, jnp.array([0.4, 0.2, 0.4]), config=PolicyConfig(gain=2.0, max_speed=0.5))
    max_batch = args.max_batch or (1024 if (args.quick and on_cpu) else 16384)
    batches = [4**i for i in range(0, 8) if 4**i <= max_batch]
    if batches[-1] != max_batch:
        batches.append(max_batch)
    work = (4e3 if args.quick else 2e4) if on_cpu else (4e6 if args.quick else 2e7)
    load_before = os.getloadavg()
    print(
        f"device: {jax.devices()[0]}  arm: {args.model} ({arm.n_joints} joints, {arm.n_spheres} spheres, "
        f"{arm.kinematics} kinematics)  "
        f"field: {field_description}",
        flush=True,
    )
    print("throughput:", flush=True)
    rows = throughput(
        arm,
        policy,
        batches,
        args.modes,
        work=work,
        max_steps=200 if args.quick else 1000,
        repeats=2 if args.quick else 3,
        dt=0.01,
    )
    print("breakdown:", flush=True)
    parts = breakdown(arm, policy, args.breakdown_batch or 256, repeats=3 if args.quick else 10)
    report = {
        "benchmark": "arm rollout speed (FK + Jacobians + field at all spheres + solve + limits, per arm-step)",
        "quick": args.quick,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "jax_version": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "matmul_precision": args.matmul_precision or "default",
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "arm": {"model": args.model, "joints": arm.n_joints, "spheres": arm.n_spheres, "kinematics": arm.kinematics},
        "field": field_description,
        "controller": {k: getattr(ArmConfig(), k) for k in ArmConfig.__dataclass_fields__},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "throughput": rows,
        "breakdown": parts,
    }
    atomic_write_json(args.out, report)
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
