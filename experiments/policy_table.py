"""Reach table: the paper's policy and the geodesic-guided one on the six synthetic scenes.

    python experiments/policy_table.py                                   # all scenes x {exact, fusion, single}
    python experiments/policy_table.py --scenes table office --fields exact fusion
    python experiments/policy_table.py --quick --out /tmp/pt.json        # tests: tiny

For each scene (``vger_jax.scenes``, exact signed distance known), each field — the exact
geometry, a SIREN UDF fitted (``vger_jax.udf.fit_udf``, preset "quick") to the multi-view
fused cloud, and one fitted to the single-view (smeared depth) cloud — and each policy —
"paper" (``make_policy``: metric over the straight-line attractor) and "guided"
(``make_guided_policy``: the same metric over geodesic guidance built on that field) — the
policy is rolled out from random feasible starts (uniform in the scene box, true clearance
>= r, able to reach the goal in the true geometry) to each goal (the scene's goals with true
clearance >= ``--min-goal-clearance`` whose free space connects to the starts). Everything
runs in the ground truth's normalised frame ([-1, 1] scene), where the paper's constants
apply. Reported per (scene, field, policy): reach %, collision % against the exact geometry
(true signed distance < 0 anywhere on the trajectory), closest true clearance, closest
approach to the full-resolution cloud (UDF fields), mean path length / true geodesic
shortest path (fast marching on the exact geometry with clearance 0.02, 96^3 grid;
over reached trajectories), guidance build time (grid + map) and rollout time.
UDF fits are cached in --cache. The JSON is rewritten after every (scene, field), and a rerun
skips the entries it already holds (resume). SYNTHETIC scenes.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _common import environment, git_commit  # noqa: E402

FIELDS = {
    "exact": "exact geometry",
    "fusion": "SIREN UDF of the fused multi-view cloud",
    "single": "SIREN UDF of the single-view (smeared depth) cloud",
    "sensor": "UDF of a sensor-like multi-view scan (10 views, 160x120, noise, dropouts, flying pixels, NaNs)",
}
POLICIES = ("paper", "guided")
RECON = {"fusion": "fusion", "single": "single_smeared"}


def _fit(case, kind, points, udf_config, cache: Path):
    """The UDF of ``points`` (world), cached in ``cache``; returns (UDF, report)."""
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDF, fit_udf

    digest = hashlib.sha1(json.dumps(udf_config.to_dict(), sort_keys=True, default=str).encode()).hexdigest()[:10]
    folder = cache / f"{case.scene.name}_{kind}_{udf_config.n_points}_{udf_config.total_steps}_{digest}"
    if (folder / "udf.json").is_file():
        report = json.loads((folder / "fit_report.json").read_text()) if (folder / "fit_report.json").is_file() else {}
        return UDF.load(folder), {**report, "cached": True}
    t0 = time.perf_counter()
    kwargs = {"progress": False} if "progress" in inspect.signature(fit_udf).parameters else {}
    result = fit_udf(
        PointCloud(points=np.asarray(points, np.float32), source=f"{case.scene.name}: {kind}"), udf_config, **kwargs
    )
    report = {"fit_s": time.perf_counter() - t0, "n_points": int(result.report.get("n_points", 0))}
    result.udf.save(folder)
    (folder / "fit_report.json").write_text(json.dumps(report))
    return result.udf, {**report, "cached": False}


def _starts(case, exact_base, n, r, rng, lower, upper):
    """n random starts (normalised) with true clearance >= r that connect to the goal."""
    sim, scene = case.similarity, case.scene
    picked = []
    for _ in range(200):
        cand = rng.uniform(lower, upper, (4 * n, 3))
        clear = scene.signed_distance(sim.to_world(cand)) / sim.scale
        cand = cand[clear >= r]
        if len(cand):
            ok = np.asarray(exact_base.has_answer(jnp.asarray(cand, jnp.float32))) >= 0.999
            far = np.linalg.norm(cand - np.asarray(exact_base.goal), axis=1) > 0.1
            picked += list(cand[ok & far])
        if len(picked) >= n:
            break
    return np.asarray(picked[:n], np.float32)


def _diagnose(policy, field, scene, sim, starts, traj, reached, signed, cloud_tree, r, max_rows=64):
    """Why each failing trajectory failed (guided policy): per unreached or colliding
    trajectory, where it ended, the field there against the true distance and the cloud's,
    whether the map had an answer at its start and end, its last-100-step displacement, and
    for a collision the field vs the truth where it came closest. Normalised units."""
    base = policy.base
    goal = np.asarray(base.goal, np.float64)
    bad = np.flatnonzero(~reached | (signed.min(axis=1) < 0))
    rows, counts = [], {}
    for i in bad[:max_rows]:
        t = traj[i]
        end = t[-1]
        j = int(np.argmin(signed[i]))
        pts = np.stack([end, t[j], starts[i]]).astype(np.float32)
        f_vals = np.asarray(field(jnp.asarray(pts)))
        ans = np.asarray(base.has_answer(jnp.asarray(pts)))
        d_cloud = cloud_tree.query(pts.astype(np.float64))[0] if cloud_tree is not None else [None] * 3
        true_end = float(signed[i, -1])
        moved = float(np.linalg.norm(t[-1] - t[-101])) if len(t) > 101 else None
        goal_err = float(np.linalg.norm(end - goal))
        collided = bool(signed[i].min() < 0)
        if ans[2] < 0.5:
            cause = "start without answer"
        elif collided:
            cause = "collision"
        elif moved is not None and moved > 0.05:
            cause = "still moving"
        elif ans[0] < 0.5:
            cause = "stopped where the map has no answer"
        elif goal_err < 2 * r:
            cause = "stopped near the goal"
        else:
            cause = "stopped with an answer"
        counts[cause] = counts.get(cause, 0) + 1
        rows.append(
            {
                "index": int(i),
                "cause": cause,
                "end": end.tolist(),
                "goal_error": goal_err,
                "moved_last_100": moved,
                "field_end": float(f_vals[0]),
                "true_end": true_end,
                "cloud_end": None if d_cloud[0] is None else float(d_cloud[0]),
                "answer_start": float(ans[2]),
                "answer_end": float(ans[0]),
                "geodesic_end": float(np.asarray(base.geodesic_distance(jnp.asarray(end[None], jnp.float32)))[0]),
                "closest_true": float(signed[i, j]),
                "field_at_closest": float(f_vals[1]),
                "cloud_at_closest": None if d_cloud[1] is None else float(d_cloud[1]),
            }
        )
    if len(bad) > max_rows:
        counts["not diagnosed (beyond max_rows)"] = int(len(bad) - max_rows)
    return {"counts": counts, "trajectories": rows}


def main(argv=None) -> dict:
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.metrics.trajectory import closest_approach
    from vger_jax.policy import (
        GoalUnreachableError,
        GuidanceConfig,
        PolicyConfig,
        field_error_margin,
        geodesic_guidance,
        guidance_clearance,
        guidance_grid,
        make_guided_policy,
        make_policy,
        rollout,
    )
    from vger_jax.scenes import SCENE_NAMES, field_in_normalized_frame
    from vger_jax.udf import UDFConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "json" / "policy_table.json")
    parser.add_argument("--cache", type=Path, default=Path("results/policy_table_cache"), help="UDF fit cache")
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--fields", nargs="+", default=list(FIELDS), choices=list(FIELDS))
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    parser.add_argument("--starts", type=int, default=64, help="random feasible starts per goal")
    parser.add_argument("--goals", type=int, default=3, help="at most this many of the scene's goals")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--goal-tolerance", type=float, default=0.02, help="normalised units")
    parser.add_argument("--min-goal-clearance", type=float, default=0.03, help="normalised units, true geometry")
    parser.add_argument("--resolution", type=int, default=64, help="guidance grid samples per axis")
    parser.add_argument(
        "--robot-radius",
        type=float,
        default=0.02,
        help="normalised units: a trajectory closer than this to a point of the full cloud counts in cloud_within_radius_pct",
    )
    parser.add_argument(
        "--inflation",
        default="0",
        help="added to guidance's r for UDF fields (normalised units; the field's over-read), or 'auto': "
        "field_error_margin of the field against the full cloud within r (its --inflation-quantile)",
    )
    parser.add_argument("--inflation-quantile", type=float, default=0.99, help="quantile for --inflation auto")
    parser.add_argument("--udf-preset", default="quick", help="UDFConfig preset of the UDF fields (vger fit's default)")
    parser.add_argument("--quick", action="store_true", help="tiny renders, a tiny UDF, few starts (tests)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--print-table", action="store_true", help="print the markdown table of --out and stop")
    args = parser.parse_args(argv)
    if args.print_table:
        payload = json.loads(args.out.read_text())
        print(markdown(payload))
        return payload

    settings = bench.BenchmarkSettings.quick() if args.quick else bench.BenchmarkSettings()
    udf_config = (
        UDFConfig.preset(args.udf_preset, n_points=500, surface_batch=250, epochs_per_lr=3)
        if args.quick
        else UDFConfig.preset(args.udf_preset)
    )
    config = PolicyConfig()
    r = guidance_clearance(config.k, config.beta, config.eps, GuidanceConfig())
    payload = json.loads(args.out.read_text()) if args.out.is_file() else {}
    payload.update(
        {
            "what": "reach table, paper vs geodesic-guided policy; SYNTHETIC scenes",
            "commit": git_commit(),
            "environment": environment(),
            "policy_config": config.__dict__,
            "guidance_r": r,
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "udf_config": udf_config.to_dict(),
        }
    )
    rows = payload.setdefault("rows", {})
    for scene_name in args.scenes:
        case = None
        for field_kind in args.fields:
            key = f"{scene_name}/{field_kind}"
            if key in rows and all(p in rows[key]["policies"] for p in args.policies):
                print(f"{key}: done already", flush=True)
                continue
            if case is None:
                case = bench.prepare_case(scene_name, settings)
                sim, scene = case.similarity, case.scene
                lower = sim.to_normalized(scene.bounds_min).astype(np.float64)
                upper = sim.to_normalized(scene.bounds_max).astype(np.float64)
                exact_field = field_in_normalized_frame(scene.field, sim)
                t0 = time.perf_counter()
                ref_grid = guidance_grid(exact_field, lower, upper, resolution=32 if args.quick else 96)
                r_ref = 0.02  # the true shortest path: clearance of about one reference grid spacing
                exact_grid = guidance_grid(exact_field, lower, upper, resolution=args.resolution)
                goals, refs = [], []
                for g in sim.to_normalized(scene.goals)[: args.goals]:
                    if scene.signed_distance(sim.to_world(g[None]))[0] / sim.scale < args.min_goal_clearance:
                        continue
                    try:
                        refs.append(geodesic_guidance(ref_grid, g, r=r_ref))
                        goals.append(g)
                    except GoalUnreachableError as err:
                        print(f"{scene_name}: goal {g.tolist()} skipped: {err}", flush=True)
                rng = np.random.default_rng(args.seed)
                starts = [
                    _starts(case, geodesic_guidance(exact_grid, g, r=r), args.starts, r, rng, lower, upper)
                    for g in goals
                ]
                geodesic = [np.asarray(ref.geodesic_distance(jnp.asarray(s))) for ref, s in zip(refs, starts)]
                print(
                    f"{scene_name}: {len(goals)} goals, {[len(s) for s in starts]} starts, "
                    f"reference maps {time.perf_counter() - t0:.1f} s",
                    flush=True,
                )
            entry = {
                "field": FIELDS[field_kind],
                "goals": [g.tolist() for g in goals],
                "n_starts": [len(s) for s in starts],
                "policies": {},
            }
            cloud_tree = None
            inflation = 0.0
            if field_kind == "exact":
                field = exact_field
            else:
                if field_kind == "sensor":
                    from vger_jax.scenes.sensor import SensorModel, sensor_cloud

                    points, _ = sensor_cloud(
                        scene,
                        n_views=2 if args.quick else 10,
                        width=40 if args.quick else 160,
                        height=30 if args.quick else 120,
                        model=SensorModel(seed=args.seed),
                    )
                    points = points[np.all(np.isfinite(points), axis=1)]
                else:
                    points = bench.reconstruct(case, RECON[field_kind], settings).points
                udf, fit_report = _fit(case, field_kind, points, udf_config, args.cache)
                field = field_in_normalized_frame(udf, sim)
                entry["fit"] = fit_report
                entry["udf_preset"] = args.udf_preset
                entry["udf_config"] = udf_config.to_dict()
                from scipy.spatial import cKDTree

                full = sim.to_normalized(np.asarray(points, np.float64))
                cloud_tree = cKDTree(full[np.all(np.isfinite(full), axis=1)])
                entry["cloud_points"] = int(cloud_tree.n)
                if args.inflation == "auto":
                    margin = field_error_margin(
                        field, full, band=r, quantile=args.inflation_quantile, n_queries=2000 if args.quick else 20_000
                    )
                    entry["field_error"] = margin
                    inflation = margin["margin"]
                else:
                    inflation = float(args.inflation)
                entry["inflation"] = inflation
            grid = None
            for policy_name in args.policies:
                stats = {
                    "reached": [],
                    "collided": [],
                    "path_ratio": [],
                    "true_clearance": [],
                    "cloud_approach": [],
                    "build_s": [],
                    "rollout_s": [],
                    "errors": [],
                }
                if policy_name == "guided":
                    t0 = time.perf_counter()
                    grid = guidance_grid(field, lower, upper, resolution=args.resolution)
                    stats["grid_s"] = time.perf_counter() - t0
                for gi, (g, s) in enumerate(zip(goals, starts)):
                    t0 = time.perf_counter()
                    try:
                        if policy_name == "paper":
                            policy = make_policy(field, jnp.asarray(g, jnp.float32), config=config)
                        else:
                            policy = make_guided_policy(
                                field,
                                g,
                                grid=grid,
                                config=config,
                                guidance=GuidanceConfig(
                                    resolution=args.resolution, inflation=inflation if field_kind != "exact" else 0.0
                                ),
                            )
                    except GoalUnreachableError as err:  # the fitted field may close the goal in
                        stats["errors"].append(str(err))
                        stats["reached"] += [False] * len(s)
                        stats["collided"] += [False] * len(s)
                        continue
                    build = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    try:
                        out = rollout(
                            policy, jnp.asarray(s), steps=args.steps, dt=args.dt, goal_tolerance=args.goal_tolerance
                        )
                        traj = np.asarray(out.trajectories)
                    except GoalUnreachableError as err:
                        stats["errors"].append(str(err))
                        stats["reached"] += [False] * len(s)
                        stats["collided"] += [False] * len(s)
                        continue
                    stats["rollout_s"].append(time.perf_counter() - t0)
                    stats["build_s"].append(build)
                    reached = np.asarray(out.reached)
                    signed = (
                        scene.signed_distance(sim.to_world(traj.reshape(-1, 3))).reshape(traj.shape[:2]) / sim.scale
                    )
                    clear = signed.min(axis=1)
                    stats["reached"] += reached.tolist()
                    stats["collided"] += (clear < 0).tolist()
                    stats["true_clearance"].append(float(clear.min()))
                    if cloud_tree is not None:
                        approach = closest_approach(traj, None, tree=cloud_tree)
                        stats["cloud_approach"].append(float(approach.min()))
                        stats.setdefault("within_radius", []).extend((approach < args.robot_radius).tolist())
                    if policy_name == "guided":
                        diag = _diagnose(policy, field, scene, sim, s, traj, reached, signed, cloud_tree, r)
                        stats.setdefault("diagnosis", []).append(diag)
                    ratio = np.asarray(out.path_length) / np.maximum(geodesic[gi], 1e-6)
                    stats["path_ratio"] += ratio[reached].tolist()
                n = len(stats["reached"])
                summary = {
                    "n_rollouts": n,
                    "reach_pct": 100.0 * float(np.mean(stats["reached"])) if n else None,
                    "collision_pct": 100.0 * float(np.mean(stats["collided"])) if n else None,
                    "mean_path_over_geodesic": float(np.mean(stats["path_ratio"])) if stats["path_ratio"] else None,
                    "min_true_clearance": min(stats["true_clearance"]) if stats["true_clearance"] else None,
                    "min_cloud_approach": min(stats["cloud_approach"]) if stats["cloud_approach"] else None,
                    "cloud_within_radius_pct": 100.0 * float(np.mean(stats["within_radius"]))
                    if stats.get("within_radius")
                    else None,
                    "grid_s": stats.get("grid_s"),
                    "map_s_mean": float(np.mean(stats["build_s"])) if stats["build_s"] else None,
                    "rollout_s_mean": float(np.mean(stats["rollout_s"])) if stats["rollout_s"] else None,
                    "errors": stats["errors"],
                    "diagnosis": stats.get("diagnosis"),
                }
                entry["policies"][policy_name] = summary
                print(
                    f"{key} {policy_name}: "
                    + json.dumps({k: v for k, v in summary.items() if k not in ("errors", "diagnosis")}),
                    flush=True,
                )
            rows[key] = entry
            _write(args.out, payload)
    _write(args.out, payload)
    return payload


def markdown(payload: dict) -> str:
    """The table of a payload: one row per (scene, field, policy)."""
    head = (
        "| scene | field | policy | rollouts | reach % | collision % | path / geodesic | min true clearance "
        "| min cloud approach | within radius of cloud % | inflation | grid s | map s / goal | rollout s / goal |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    fmt = lambda v, f="{:.3g}": "–" if v is None else f.format(v)
    for key, entry in payload.get("rows", {}).items():
        scene, field = key.split("/")
        for name, row in entry["policies"].items():
            inflation = entry.get("inflation") if name == "guided" and field != "exact" else None
            lines.append(
                f"| {scene} | {field} | {name} | {row['n_rollouts']} | {fmt(row['reach_pct'], '{:.1f}')} | "
                f"{fmt(row['collision_pct'], '{:.1f}')} | {fmt(row['mean_path_over_geodesic'], '{:.3f}')} | "
                f"{fmt(row['min_true_clearance'])} | {fmt(row['min_cloud_approach'])} | "
                f"{fmt(row.get('cloud_within_radius_pct'), '{:.1f}')} | {fmt(inflation)} | {fmt(row['grid_s'])} | "
                f"{fmt(row['map_s_mean'])} | {fmt(row['rollout_s_mean'])} |"
            )
    return "\n".join(lines)


def _write(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=float))
    tmp.replace(path)


if __name__ == "__main__":
    main()
