"""One process of a multi-process (multi-host) run, as docs/SCALING.md describes it; run by
tests/test_parallel.py as 2 processes x 2 CPU devices on one machine.

    python tests/_parallel_multiprocess.py COORDINATOR_ADDRESS NUM_PROCESSES PROCESS_ID

Every process runs the same script on the same data; each integrates its devices' slice of
the batch; ``to_host`` gathers the result everywhere. Prints one JSON line.
"""

import json
import sys

import vger_jax  # noqa: F401  (the project's XLA flags, before jax starts)

# isort: split

import jax


def main(coordinator_address: str, num_processes: int, process_id: int) -> dict:
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id
    )

    import jax.numpy as jnp
    import numpy as np

    from vger_jax.parallel import make_mesh, to_host
    from vger_jax.policy import PolicyConfig, make_policy, rollout, sphere

    mesh = make_mesh()  # every process's devices
    policy = make_policy(
        sphere([0.0, 0.0, 0.0], 0.3),
        jnp.asarray([1.0, 0.0, 0.0], jnp.float32),
        config=PolicyConfig(gain=2.0, max_speed=1.0),
    )
    rng = np.random.default_rng(0)  # the same starts on every process
    starts = np.concatenate([np.full((7, 1), -1.0), rng.uniform(-0.5, 0.5, (7, 2))], 1).astype(np.float32)
    result = to_host(rollout(policy, starts, steps=30, dt=0.02, mesh=mesh))
    local = rollout(policy, starts, steps=30, dt=0.02)  # this process alone, one device
    out = {
        "process_id": jax.process_index(),
        "process_count": jax.process_count(),
        "global_devices": jax.device_count(),
        "local_devices": jax.local_device_count(),
        "multi_process_mesh": bool(mesh.is_multi_process),
        "shape": list(result.trajectories.shape),
        "diff": max(
            float(np.max(np.abs(a - np.asarray(b)))) for a, b in zip(jax.tree.leaves(result), jax.tree.leaves(local))
        ),
    }
    jax.distributed.shutdown()
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))), flush=True)
