"""Guidance build time and the no-NaN sweep: the paper's SIREN on a grid, then the map.

    python experiments/bench_guidance.py --out benchmarks/bench_guidance_cpu.json
    python experiments/bench_guidance.py --quick --out /tmp/bg.json          # tests

Runs on whatever device jax sees (CPU or one GPU; nothing in it names a device): the field
evaluation on the grid is jitted JAX on that device, the fast marching (scikit-fmm) and the
distance transform run on the host CPU. The field is the paper's SIREN (3 x 256, omega0 25,
random reference initialisation: the cost does not depend on the weights) made to look like a
scene by adding the exact distance of a box, so that part of the grid is blocked; and, for
comparison, the analytic box alone; and the quick preset's field (``UDFConfig.quick``: the same
SIREN blended with a 128^3 distance grid of a cloud, here 20 000 points on the box's surface),
whose network the grid sampling skips where the field is its distance grid alone
(``guidance_grid(skip_far=True)``, the default; the row "..._no_skip" evaluates it everywhere).
Reported: grid evaluation seconds (compile excluded: the first call is a warm-up, best of
--repeats), map seconds (FMM + EDT, best of --repeats), total = grid + map, each as wall time
and as this process's CPU time (``time.process_time``: on a contended machine the wall time
includes other processes' share), and the count of non-finite velocities and Jacobians of the guided
policy over --states random states (uniform in a box 20 % larger than the grid, a tenth of
them on the box's surface, a tenth inside it).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401

# isort: split

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import struct  # noqa: E402

from vger_jax.policy import box, geodesic_guidance, guidance_grid, make_policy  # noqa: E402
from vger_jax.storage import atomic_write_json  # noqa: E402
from vger_jax.udf import init_udf  # noqa: E402


@struct.dataclass
class SirenScene:
    """|box| plus a small SIREN term: the paper network's cost with a scene's blocked cells."""

    udf: object
    solid: object

    def __call__(self, x):
        return jnp.abs(self.solid.signed(x)) + 0.01 * jnp.tanh(self.udf(x))


def _best(fn, repeats):
    """(best wall s, median wall s, CPU s of the best-wall repeat) after a warm-up call."""
    fn()  # warm-up (compile)
    times = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    best = min(times)
    return best[0], float(np.median([t for t, _ in times])), best[1]


def _quick_udf(solid, n_points=20_000, seed=0):
    """The quick preset's field structure: the SIREN (random reference initialisation) blended
    with the 128^3 distance grid of ``n_points`` points on ``solid``'s surface (box faces)."""
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.grid import distance_grid

    rng = np.random.default_rng(seed)
    c, e = np.asarray(solid.center, np.float64), np.asarray(solid.half_extents, np.float64)
    p = rng.uniform(-1.0, 1.0, (n_points, 3))
    axis = rng.integers(0, 3, n_points)
    p[np.arange(n_points), axis] = np.sign(p[np.arange(n_points), axis])
    pts = c + e * p
    config = UDFConfig.quick()
    grid = jnp.asarray(distance_grid(pts, config.grid_resolution, config.grid_half_width))
    return init_udf(jax.random.key(0), config).replace(grid=grid)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--quick", action="store_true", help="16^3 grid, 1e4 states, one repeat")
    parser.add_argument("--label", default="", help="free text recorded with the numbers (machine, contention)")
    args = parser.parse_args(argv)
    if args.quick:
        args.resolution, args.states, args.repeats = 16, 10_000, 1
    load_start = os.getloadavg()
    lower, upper = np.full(3, -1.0), np.full(3, 1.0)
    solid = box((0.2, 0.0, 0.0), (0.1, 0.5, 0.5))
    quick = _quick_udf(solid) if not args.quick else None
    fields = {
        "siren_3x256_plus_box": SirenScene(init_udf(jax.random.key(0)), solid),
        "analytic_box": solid,
        **({"quick_preset_udf": quick, "quick_preset_udf_no_skip": quick} if quick is not None else {}),
    }
    goal = np.array([0.8, 0.0, 0.0])
    rows = {}
    for name, field in fields.items():
        skip = not name.endswith("_no_skip")
        sample = lambda: guidance_grid(field, lower, upper, resolution=args.resolution, skip_far=skip)
        grid_best, grid_median, grid_cpu = _best(sample, args.repeats)
        grid = sample()
        map_best, map_median, map_cpu = _best(lambda: geodesic_guidance(grid, goal), args.repeats)
        rows[name] = {
            "grid_s_best": grid_best,
            "grid_s_median": grid_median,
            "grid_cpu_s": grid_cpu,
            "map_s_best": map_best,
            "map_s_median": map_median,
            "map_cpu_s": map_cpu,
            "total_s_best": grid_best + map_best,
            "total_cpu_s": grid_cpu + map_cpu,
        }
        print(name, rows[name], flush=True)
    # No NaN / inf: velocities and Jacobians of the guided policy over random states.
    field = fields["analytic_box"]
    grid = guidance_grid(field, lower, upper, resolution=args.resolution)
    policy = make_policy(field, jnp.asarray(goal, jnp.float32), base=geodesic_guidance(grid, goal))
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.2, 1.2, (args.states, 3)).astype(np.float32)
    m = args.states // 10
    x[:m, 0] = 0.3  # on the box's +x face
    x[:m, 1:] = rng.uniform(-0.5, 0.5, (m, 2))
    x[m : 2 * m] = rng.uniform((0.1, -0.5, -0.5), (0.3, 0.5, 0.5), (m, 3))  # inside (blocked cells)
    velocity = jax.jit(lambda p, y: p(y))
    jacobian = jax.jit(lambda p, y: jax.vmap(jax.jacfwd(p))(y))
    bad_v = bad_j = 0
    t0 = time.perf_counter()
    for i in range(0, len(x), 65_536):
        chunk = jnp.asarray(x[i : i + 65_536])
        bad_v += int((~np.isfinite(np.asarray(velocity(policy, chunk)))).any(axis=-1).sum())
        if i < 4 * 65_536:  # Jacobians on the first 262 144 states (they cost 3 passes)
            bad_j += int((~np.isfinite(np.asarray(jacobian(policy, chunk)))).any(axis=(-1, -2)).sum())
    payload = {
        "what": "geodesic guidance build time (grid of the field + fast-marching map) and a NaN sweep",
        "label": args.label,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": os.getloadavg(),
        "resolution": args.resolution,
        "repeats": args.repeats,
        "rows": rows,
        "states": args.states,
        "nonfinite_velocities": bad_v,
        "jacobian_states": min(args.states, 4 * 65_536),
        "nonfinite_jacobians": bad_j,
        "nan_sweep_s": time.perf_counter() - t0,
    }
    atomic_write_json(args.out, payload)
    print(f"{bad_v} non-finite velocities of {args.states}; {bad_j} non-finite Jacobians", flush=True)
    return payload


if __name__ == "__main__":
    main()
