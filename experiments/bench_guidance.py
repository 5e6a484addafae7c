"""Guidance build time and the no-NaN sweep: the paper's SIREN on a grid, then the map.

    python experiments/bench_guidance.py --out benchmarks/bench_guidance_cpu.json
    python experiments/bench_guidance.py --quick --out /tmp/bg.json          # tests
    python experiments/bench_guidance.py --solver jax --out /tmp/bg_jax.json # one eikonal solver only
    python experiments/bench_guidance.py --sweep-only --states 1000000 --out /tmp/bg_sweep.json  # NaN sweep

Runs on whatever device jax sees (CPU or one GPU; nothing in it names a device): the field
evaluation on the grid is jitted JAX on that device; the map's eikonal solve is scikit-fmm
(host CPU) or the jitted solver (``vger_jax.policy.eikonal``, on jax's device), chosen by
``--solver`` (default ``all``: each one that runs here, scikit-fmm only where it imports; the
first is the one ``GuidanceConfig(solver="auto")`` picks); the distance transform and the node
gradients run on the host CPU. The field is the paper's SIREN (3 x 256, omega0 25, random
reference initialisation: the cost does not depend on the weights) made to look like a scene
by adding the exact distance of a box, so that part of the grid is blocked; for
comparison, the analytic box alone; and the quick preset's field (``UDFConfig.quick``: the same
SIREN blended with a 128^3 distance grid of a cloud, here 20 000 points on the box's surface),
whose network the grid sampling skips where the field is its distance grid alone
(``guidance_grid(skip_far=True)``, the default; the row "..._no_skip" evaluates it everywhere).
Reported: grid evaluation seconds (compile excluded: the
first call is a warm-up, best of --repeats; wall and process CPU time), map seconds (solve + EDT + gradients, best of
--repeats) and total = grid + map, for the first solver; per solver (``by_solver``): the
map's seconds split into the solve (``_marching_distance``), the node gradients (np.gradient)
and the rest (mask, EDT), each wall and process CPU time (best of --repeats; on a shared CPU
the wall times are contended), the solve's compile (first call minus best) and its
iteration count; then the count of non-finite velocities and Jacobians of the guided policy
(first solver) over --states random states (Jacobians on the first --jacobian-states; uniform
in a box 20 % larger than the grid, a tenth of them on the box's surface, a tenth inside it),
for each of --sweep-fields (default:
the analytic box and, without --quick, the quick preset's field; the top-level counts are the
first's, ``sweep`` holds each). --sweep-only skips the timings.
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
from vger_jax.policy import guidance as guidance_module  # noqa: E402
from vger_jax.policy.guidance import SOLVERS, GuidanceConfig, resolve_solver  # noqa: E402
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


def _solvers(choice: str) -> list[str]:
    """The eikonal solvers to time: ``choice`` resolved, or for "all" the one "auto" picks
    here first, then the other where it runs (scikit-fmm only where it imports)."""
    if choice != "all":
        return [resolve_solver(choice)]
    first = resolve_solver("auto")
    if first == "fmm":
        return ["fmm", "jax"]
    try:
        import skfmm  # noqa: F401
    except ImportError:
        return ["jax"]
    return ["jax", "fmm"]


def _map_timing(grid, goal, solver: str, repeats: int) -> dict:
    """The map built by ``solver``: its seconds split into the solve (``_marching_distance``,
    wrapped for the timing), the node gradients and the rest; wall and process CPU, best of
    ``repeats`` after a first call (compile)."""
    inner = guidance_module._marching_distance
    solves: list = []

    def timed(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        out = inner(*a, **k)
        solves.append((time.perf_counter() - t0, time.process_time() - c0, out[1]))
        return out

    config = GuidanceConfig(solver=solver)
    runs = []
    guidance_module._marching_distance = timed
    try:
        for _ in range(repeats + 1):
            t0, c0 = time.perf_counter(), time.process_time()
            g = geodesic_guidance(grid, goal, config=config)
            jax.block_until_ready(g.distance)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            filled = np.asarray(g.distance, np.float64)
            t1, c1 = time.perf_counter(), time.process_time()
            np.gradient(filled, *grid.spacing, edge_order=2)  # the build's node gradients, timed alone
            runs.append((wall, cpu, time.perf_counter() - t1, time.process_time() - c1))
    finally:
        guidance_module._marching_distance = inner
    first, rest = (runs[0], solves[0]), list(zip(runs[1:], solves[1:]))
    best = min(rest, key=lambda r: r[0][0])
    (wall, cpu, g_wall, g_cpu), (s_wall, s_cpu, info) = best
    return {
        "map_s_best": wall,
        "map_cpu_s": cpu,
        "map_s_median": float(np.median([r[0][0] for r in rest])),
        "solve_s": s_wall,
        "solve_cpu_s": s_cpu,
        "solve_first_call_s": first[1][0],
        "solve_compile_s": max(first[1][0] - s_wall, 0.0),
        "gradient_s": g_wall,
        "gradient_cpu_s": g_cpu,
        "rest_s": wall - s_wall - g_wall,
        "solve_info": {k: v for k, v in info.items() if k != "solver"},
    }


def _nan_sweep(
    field,
    goal,
    lower,
    upper,
    resolution: int,
    solver: str,
    states: int,
    jacobian_states: int = 4 * 65_536,
    seed: int = 0,
) -> dict:
    """Non-finite velocities and Jacobians of the guided policy over ``field`` at ``states``
    random states: uniform in a box 20 % larger than the grid, a tenth on the box's +x face (on
    the surface), a tenth inside the box (blocked cells); Jacobians on the first
    ``jacobian_states`` (rounded up to whole chunks of 65 536, at most ``states``)."""
    grid = guidance_grid(field, lower, upper, resolution=resolution)
    base = geodesic_guidance(grid, goal, config=GuidanceConfig(solver=solver))
    policy = make_policy(field, jnp.asarray(goal, jnp.float32), base=base)
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.2, 1.2, (states, 3)).astype(np.float32)
    m = states // 10
    x[:m, 0] = 0.3  # on the box's +x face
    x[:m, 1:] = rng.uniform(-0.5, 0.5, (m, 2))
    x[m : 2 * m] = rng.uniform((0.1, -0.5, -0.5), (0.3, 0.5, 0.5), (m, 3))  # inside (blocked cells)
    velocity = jax.jit(lambda p, y: p(y))
    jacobian = jax.jit(lambda p, y: jax.vmap(jax.jacfwd(p))(y))
    bad_v = bad_j = n_j = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(0, len(x), 65_536):
        chunk = jnp.asarray(x[i : i + 65_536])
        bad_v += int((~np.isfinite(np.asarray(velocity(policy, chunk)))).any(axis=-1).sum())
        if i < jacobian_states:  # Jacobians on the first jacobian_states (they cost 3 passes)
            bad_j += int((~np.isfinite(np.asarray(jacobian(policy, chunk)))).any(axis=(-1, -2)).sum())
            n_j = min(i + 65_536, states)
    return {
        "states": states,
        "nonfinite_velocities": bad_v,
        "jacobian_states": n_j,
        "nonfinite_jacobians": bad_j,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--quick", action="store_true", help="16^3 grid, 1e4 states, one repeat")
    parser.add_argument("--label", default="", help="free text recorded with the numbers (machine, contention)")
    parser.add_argument(
        "--solver",
        choices=("all", *SOLVERS),
        default="all",
        help="the map's eikonal solver (GuidanceConfig.solver); all: each one that runs here, auto's pick first",
    )
    parser.add_argument(
        "--sweep-fields",
        nargs="+",
        default=None,
        help="fields of the NaN sweep (default: analytic_box, and quick_preset_udf where it is built, i.e. "
        "without --quick); choices: analytic_box, siren_3x256_plus_box, quick_preset_udf",
    )
    parser.add_argument("--sweep-only", action="store_true", help="skip the build timings, run the NaN sweep alone")
    parser.add_argument("--jacobian-states", type=int, default=4 * 65_536, help="the sweep's states with Jacobians")
    args = parser.parse_args(argv)
    if args.quick:
        args.resolution, args.states, args.repeats = 16, 10_000, 1
    solvers = _solvers(args.solver)
    load_start = os.getloadavg()
    lower, upper = np.full(3, -1.0), np.full(3, 1.0)
    solid = box((0.2, 0.0, 0.0), (0.1, 0.5, 0.5))
    quick = _quick_udf(solid) if not args.quick else None
    fields = {
        "siren_3x256_plus_box": SirenScene(init_udf(jax.random.key(0)), solid),
        "analytic_box": solid,
        **({"quick_preset_udf": quick, "quick_preset_udf_no_skip": quick} if quick is not None else {}),
    }
    sweep_fields = args.sweep_fields or ["analytic_box", *(["quick_preset_udf"] if quick is not None else [])]
    unknown = [name for name in sweep_fields if name not in fields or name.endswith("_no_skip")]
    if unknown:
        raise SystemExit(f"--sweep-fields: {', '.join(unknown)} not among this run's fields ({', '.join(fields)})")
    goal = np.array([0.8, 0.0, 0.0])
    rows = {}
    for name, field in {} if args.sweep_only else fields.items():
        skip = not name.endswith("_no_skip")
        sample = lambda: guidance_grid(field, lower, upper, resolution=args.resolution, skip_far=skip)
        grid_best, grid_median, grid_cpu = _best(sample, args.repeats)
        grid = sample()
        by_solver = {solver: _map_timing(grid, goal, solver, args.repeats) for solver in solvers}
        main_row = by_solver[solvers[0]]
        rows[name] = {
            "grid_s_best": grid_best,
            "grid_s_median": grid_median,
            "grid_cpu_s": grid_cpu,
            "map_s_best": main_row["map_s_best"],
            "map_s_median": main_row["map_s_median"],
            "map_cpu_s": main_row["map_cpu_s"],
            "total_s_best": grid_best + main_row["map_s_best"],
            "total_cpu_s": grid_cpu + main_row["map_cpu_s"],
            "solver": solvers[0],
            "by_solver": by_solver,
        }
        parts = [
            f"{k}: map {r['map_s_best']:.3f} s (solve {r['solve_s']:.3f} s, cpu {r['solve_cpu_s']:.3f}, "
            f"compile {r['solve_compile_s']:.2f}; gradients {r['gradient_s']:.3f}; rest {r['rest_s']:.3f})"
            for k, r in by_solver.items()
        ]
        print(f"{name}: grid {grid_best:.3f} s; " + "; ".join(parts), flush=True)
    # No NaN / inf: velocities and Jacobians of the guided policy over random states.
    t0 = time.perf_counter()
    sweep = {}
    for name in sweep_fields:
        sweep[name] = _nan_sweep(
            fields[name], goal, lower, upper, args.resolution, solvers[0], args.states, args.jacobian_states
        )
        print(f"sweep {name}: " + ", ".join(f"{k} {v}" for k, v in sweep[name].items()), flush=True)
    first = sweep[sweep_fields[0]]
    payload = {
        "what": "geodesic guidance build time (grid of the field + fast-marching map) and a NaN sweep",
        "label": args.label,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "platform": platform.platform(),
        "resolution": args.resolution,
        "solver_choice": args.solver,
        "solvers": solvers,
        "repeats": args.repeats,
        "rows": rows,
        "states": args.states,
        "sweep_field": sweep_fields[0],
        "nonfinite_velocities": first["nonfinite_velocities"],
        "jacobian_states": first["jacobian_states"],
        "nonfinite_jacobians": first["nonfinite_jacobians"],
        "nan_sweep_s": time.perf_counter() - t0,
        "sweep": sweep,
        "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": os.getloadavg(),
    }
    atomic_write_json(args.out, payload)
    for name, row in sweep.items():
        print(
            f"{name}: {row['nonfinite_velocities']} non-finite velocities of {args.states}; "
            f"{row['nonfinite_jacobians']} non-finite Jacobians of {row['jacobian_states']}",
            flush=True,
        )
    return payload


if __name__ == "__main__":
    main()
