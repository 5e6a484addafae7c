"""Run by tests/test_parallel.py in a fresh process with 4 forced CPU host devices (XLA_FLAGS
must be set before jax starts). Prints one JSON line of measured differences and shardings;
the test asserts on them."""

import importlib
import json
import sys

import vger_jax  # noqa: F401  (the project's XLA flags, before jax starts)

# isort: split

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller
from vger_jax.parallel import batch_map, make_mesh, pad_batch, shard_batch
from vger_jax.policy import PolicyConfig, make_policy, rollout, sphere

STEPS, DT = 60, 0.02
ARM_STEPS = 40


def _max_diff(a, b) -> float:
    leaves = jax.tree.leaves(
        jax.tree.map(
            lambda x, y: float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0)), a, b
        )
    )
    return max(leaves)


def _devices_of(x) -> int:
    return len(x.sharding.device_set)


def _policy(goal=(1.0, 0.0, 0.0)):
    return make_policy(
        sphere([0.0, 0.0, 0.0], 0.3), jnp.asarray(goal, jnp.float32), config=PolicyConfig(gain=2.0, max_speed=1.0)
    )


def _starts(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([np.full((n, 1), -1.0), rng.uniform(-0.5, 0.5, (n, 2))], 1).astype(np.float32)


def _row_fn(w, x, *, scale):
    """A batch-vectorised function with a scan inside (carry initialised from constants)."""

    def step(c, _):
        s, acc = c
        s = jnp.tanh(s @ w)
        return (s, acc + s.sum(-1)), None

    (s, acc), _ = jax.lax.scan(step, (x, jnp.zeros(x.shape[:1], x.dtype)), None, length=5)
    return {"s": s * scale, "acc": acc}


def main() -> dict:
    out = {"n_devices": jax.device_count()}
    mesh = make_mesh()
    policy = _policy()

    # batch_map on a generic function: divisible and non-divisible batches, mesh of one.
    w = jnp.asarray(np.random.default_rng(1).normal(size=(3, 3)) * 0.5, jnp.float32)
    for b in (8, 7):
        x = jnp.asarray(_starts(b, seed=b))
        got = batch_map(_row_fn, w, x, mesh=mesh, in_axes=(None, 0), static={"scale": 2.0})
        out[f"batch_map_{b}_diff"] = _max_diff(got, _row_fn(w, x, scale=2.0))
        out[f"batch_map_{b}_shape"] = list(got["s"].shape)
        out[f"batch_map_{b}_devices"] = _devices_of(got["s"])
        out[f"batch_map_{b}_spec"] = str(got["s"].sharding.spec)

    # Task-space rollouts: sharded (4 devices, batch 8 and 7), mesh of one, vs unsharded.
    for b in (8, 7):
        starts = _starts(b, seed=10 + b)
        ref = rollout(policy, starts, steps=STEPS, dt=DT, goal_tolerance=2e-2)
        got = rollout(policy, starts, steps=STEPS, dt=DT, goal_tolerance=2e-2, mesh=mesh)
        out[f"rollout_{b}_diff"] = _max_diff(got, ref)
        out[f"rollout_{b}_reached_equal"] = bool(
            np.array_equal(np.asarray(got.reached_step), np.asarray(ref.reached_step))
        )
        out[f"rollout_{b}_shape"] = list(got.trajectories.shape)
        out[f"rollout_{b}_devices"] = _devices_of(got.trajectories)
    one = make_mesh(jax.devices()[:1])
    starts = _starts(8, seed=18)
    got = rollout(policy, starts, steps=STEPS, dt=DT, goal_tolerance=2e-2, mesh=one)
    out["rollout_mesh_of_one_diff"] = _max_diff(got, rollout(policy, starts, steps=STEPS, dt=DT, goal_tolerance=2e-2))
    out["rollout_mesh_of_one_devices"] = _devices_of(got.trajectories)
    # Inputs already sharded with shard_batch (the fast path: no transfer in the call).
    padded, n = pad_batch(_starts(7, seed=17), 4)
    placed = shard_batch(padded, mesh)
    out["shard_batch_devices"] = _devices_of(placed)
    try:
        shard_batch(_starts(7), mesh)
        out["shard_batch_7_error"] = None
    except ValueError as err:
        out["shard_batch_7_error"] = str(err)
    got = rollout(policy, placed, steps=STEPS, dt=DT, goal_tolerance=2e-2, mesh=mesh)
    out["rollout_presharded_diff"] = _max_diff(
        jax.tree.map(lambda a: a[:n] if np.ndim(a) else a, got),
        rollout(policy, _starts(7, seed=17), steps=STEPS, dt=DT, goal_tolerance=2e-2),
    )

    # Gradients of a sum over a sharded batch: w.r.t. the starts (batched) and the goal (replicated).
    starts = jnp.asarray(_starts(7, seed=27))

    def loss(s, goal, m):
        r = rollout(_policy(goal), s, steps=STEPS, dt=DT, goal_tolerance=0.0, mesh=m)
        return jnp.sum(r.final_goal_error) + jnp.sum(r.path_length)

    goal = jnp.asarray([1.0, 0.1, 0.0], jnp.float32)
    g_ref = jax.grad(loss, argnums=(0, 1))(starts, goal, None)
    g_got = jax.grad(loss, argnums=(0, 1))(starts, goal, mesh)
    out["grad_start_diff"] = _max_diff(g_got[0], g_ref[0])
    out["grad_goal_diff"] = _max_diff(g_got[1], g_ref[1])
    out["grad_scale"] = max(float(jnp.max(jnp.abs(g_ref[0]))), float(jnp.max(jnp.abs(g_ref[1]))))

    # No recompilation for new values under a mesh.
    module = importlib.import_module("vger_jax.policy.rollout")
    before = module._TRACE_COUNT[0]
    jax.block_until_ready(
        rollout(_policy((0.9, 0.2, 0.1)), _starts(8, seed=99), steps=STEPS, dt=DT, goal_tolerance=2e-2, mesh=mesh)
    )
    out["rollout_retraces"] = module._TRACE_COUNT[0] - before

    # Arm (MJX kinematics): a sharded batch of 8 on 4 devices vs unsharded.
    arm = load_arm("planar3")
    controller = make_controller(_policy((0.55, -0.25, 0.0)), ArmConfig())
    rng = np.random.default_rng(3)
    lower, upper = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    q0 = (lower + (upper - lower) * rng.uniform(0.3, 0.7, (8, lower.size))).astype(np.float32)
    ref = arm_rollout(arm, controller, q0, steps=ARM_STEPS, dt=DT, record_spheres=False)
    got = arm_rollout(arm, controller, q0, steps=ARM_STEPS, dt=DT, record_spheres=False, mesh=mesh)
    out["arm_diff"] = _max_diff(got, ref)
    out["arm_shape"] = list(got.joints.shape)
    out["arm_reached_equal"] = bool(np.array_equal(np.asarray(got.reached_step), np.asarray(ref.reached_step)))
    out["arm_devices"] = _devices_of(got.joints)
    out["arm_moved"] = float(np.max(np.abs(np.asarray(ref.joints[:, -1]) - q0)))
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
    sys.stdout.flush()
