"""Reach table: the paper's policy and the geodesic-guided one on the six synthetic scenes.

    python experiments/policy_table.py                                   # all scenes x {exact, fusion, single}
    python experiments/policy_table.py --scenes table office --fields exact fusion
    python experiments/policy_table.py --quick --out /tmp/pt.json        # tests: tiny

For each scene (``vger_jax.scenes``, exact signed distance known), each field — the exact
geometry, a SIREN UDF fitted (``vger_jax.udf.fit_udf``, preset "quick") to the multi-view
fused cloud, one fitted to the single-view (smeared depth) cloud, and ones fitted to a
sensor-like multi-view scan (``vger_jax.scenes.sensor``): "sensor" passes it organised, with
its NaN rows and its pixel grid, as ``vger fit`` gets an organised PCD or NPZ (the preset's
scan cleaning then runs: for quick, the flying-pixel filter and plane smoothing on the grid),
"sensor_unfiltered" only its finite points (no cleaning) — and each policy —
"paper" (``make_policy``: metric over the straight-line attractor), "guided"
(``make_guided_policy``: geodesic guidance built on that field, the metric on approach only,
the product's default) and "guided_two_sided" (the same guidance under the paper's two-sided
metric) — the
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
    "sensor": "UDF of a sensor-like multi-view scan (10 views, 160x120, noise, dropouts, flying pixels), "
    "organised as a sensor returns it (NaN rows and pixel grid kept: the preset's scan cleaning runs)",
    "sensor_unfiltered": "UDF of the same sensor-like scan with its NaN rows dropped before the fit "
    "(the quick preset's organised-scan filter then does not run)",
}
SENSOR_FIELDS = ("sensor", "sensor_unfiltered")
# policy: GuidanceConfig.metric_sides of the guided ones (None: the paper's, no guidance)
POLICY_SIDES = {"paper": None, "guided": "approach", "guided_two_sided": "both"}
POLICIES = tuple(POLICY_SIDES)
RECON = {"fusion": "fusion", "single": "single_smeared"}


def _fit(case, kind, points, udf_config, cache: Path, grid=None):
    """The UDF of ``points`` (world; ``grid`` (height, width) for an organised scan), cached in
    ``cache``; returns (UDF, report)."""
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
        PointCloud(points=np.asarray(points, np.float32), source=f"{case.scene.name}: {kind}", grid=grid),
        udf_config,
        **kwargs,
    )
    prep = result.report.get("preprocessing", {})
    report = {
        "fit_s": time.perf_counter() - t0,
        "n_points": int(result.report.get("n_points", 0)),
        "n_full_cloud": result.report.get("n_full_cloud"),
        **{
            k: prep[k]
            for k in ("nonfinite_rows", "sparse_filter", "n_sparse_dropped", "n_flying_dropped", "n_carved", "smoothed")
            if k in prep
        },
    }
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


def _sensor_points(case, quick: bool, seed: int, *, organised: bool, udf_config):
    """(points, grid, record, kept, genuine): the sensor-like scan of ``case`` (world).

    ``organised``: every pixel a row (NaN where there is no return) and ``grid`` = (height,
    width), as an organised PCD or NPZ loads, so the fit runs the preset's scan cleaning on the
    pixel grid; else only the finite points and ``grid`` None. ``kept``: the finite points the
    fit keeps after that cleaning (``udf.train.prepare_points`` with ``udf_config``, the same
    call as the fit's; world units). ``record``: the scan's flying pixels (how many, how many
    farther than 0.1, normalised, from the true surface) and what the cleaning did with them
    (for the sparse-point filter and the flying-pixel filter, which work on rows: dropped, and
    flying pixels dropped; for plane smoothing, which moves points: that it ran). ``genuine``:
    the finite points that are not flying pixels (the sensor model knows which: SYNTHETIC only)."""
    from vger_jax.cloud import PointCloud
    from vger_jax.scenes.sensor import SensorModel, sensor_scans
    from vger_jax.udf.train import prepare_points

    scene, sim = case.scene, case.similarity
    n_views, width, height = (2, 40, 30) if quick else (10, 160, 120)
    cameras = scene.video_cameras(n_views, width, height)
    scans = sensor_scans(scene, cameras, SensorModel(seed=seed))
    rows = np.concatenate([s.organised.reshape(-1, 3) for s in scans])
    flying = np.concatenate([s.flying.reshape(-1) for s in scans])
    finite = np.all(np.isfinite(rows), axis=1)
    pts, fly = rows[finite], flying[finite]
    true = np.abs(scene.signed_distance(pts)) / sim.scale
    record = {"points": int(len(pts)), "flying": int(fly.sum()), "flying_far_0.1": int((fly & (true > 0.1)).sum())}
    grid = (height, width) if organised else None
    cloud = PointCloud(points=(rows if organised else pts).astype(np.float32), grid=grid)
    prepared = prepare_points(cloud, udf_config)
    kept = prepared.transform.to_world(prepared.full)
    prep = prepared.report["preprocessing"]
    record["smoothed"] = bool(prep.get("smoothed", False))
    # The rows the fit's cleaning kept (prepare_points: its flying-pixel and sparse-point filters), over pts.
    keep = np.isin(np.flatnonzero(finite) if organised else np.arange(len(pts)), prepared.kept_rows)
    if prep.get("flying_filter"):
        record.update(
            flying_filter_factor=udf_config.flying_factor, flying_filter_dropped=int(prep["n_flying_dropped"])
        )
    if prep.get("sparse_filter"):
        record["filter_factor"] = udf_config.outlier_factor
    record.update(
        filter_dropped=int((~keep).sum()),
        filter_dropped_flying=int((~keep & fly).sum()),
        filter_kept_flying_far_0_1=int((keep & fly & (true > 0.1)).sum()),
        fit_kept=int(len(kept)),
    )
    return (rows if organised else pts), grid, record, kept, pts[~fly]


def _connectivity(case, exact_grid, goals, starts, r, quick: bool, seed: int, udf_config) -> dict:
    """Which sensor points disconnect feasible starts from the goals (SYNTHETIC: the sensor
    model marks its flying pixels). For the sensor scan and point subsets of it, the
    guidance map over the distance to those points (on ``exact_grid``'s nodes; the quick
    preset's field is that distance farther than its blend band, 0.04-0.08, from the points,
    and r is beyond the band) at clearance r: how many starts per goal it connects (an int,
    or the ``GoalUnreachableError``), and the nearest returned points to each goal."""
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled)

    from vger_jax.policy import GoalUnreachableError, geodesic_guidance
    from vger_jax.policy.guidance import GuidanceGrid
    from vger_jax.scenes.sensor import SensorModel, sensor_scans
    from vger_jax.udf.outliers import sparse_point_mask

    scene, sim = case.scene, case.similarity
    n_views, width, height = (2, 40, 30) if quick else (10, 160, 120)
    scans = sensor_scans(scene, scene.video_cameras(n_views, width, height), SensorModel(seed=seed))
    rows = np.concatenate([s.organised.reshape(-1, 3) for s in scans])
    flying = np.concatenate([s.flying.reshape(-1) for s in scans])
    finite = np.all(np.isfinite(rows), axis=1)
    pts = sim.to_normalized(rows[finite].astype(np.float64))
    fly = flying[finite]
    true = np.abs(scene.signed_distance(rows[finite])) / sim.scale
    subsets = {"all returned points": np.ones(len(pts), bool), "minus the flying pixels": ~fly}
    for tau in (0.1, 0.2):
        subsets[f"minus the flying pixels > {tau} from the true surface"] = ~(fly & (true > tau))
    if udf_config.outlier_factor is not None:
        subsets[f"kept by the fit's filter (factor {udf_config.outlier_factor:g})"] = sparse_point_mask(
            pts, udf_config.outlier_factor, udf_config.outlier_min_neighbors
        )
    nodes = exact_grid.points().reshape(-1, 3)
    out: dict = {"r": r, "subsets": {}}
    for name, keep in subsets.items():
        sub = pts[keep]
        values = cKDTree(sub).query(nodes, workers=-1)[0].reshape(exact_grid.shape)
        cloud = jnp.asarray(sub, jnp.float32)
        field = lambda x, cloud=cloud: jnp.sqrt(jnp.min(jnp.sum((x[:, None, :] - cloud[None]) ** 2, -1), -1))
        grid = GuidanceGrid(values, exact_grid.origin, exact_grid.spacing, field, 1.0, 0.0)
        connected = []
        for g, st in zip(goals, starts):
            try:
                base = geodesic_guidance(grid, g, r=r)
                connected.append(int((np.asarray(base.has_answer(jnp.asarray(st))) >= 0.5).sum()))
            except GoalUnreachableError as err:
                connected.append(str(err))
        out["subsets"][name] = {"points": int(keep.sum()), "connected_starts": connected}
    tree = cKDTree(pts)
    out["nearest_to_goals"] = []
    for g in goals:
        d, i = tree.query(np.asarray(g, np.float64), k=5)
        out["nearest_to_goals"].append(
            {"distance": d.tolist(), "flying": fly[i].tolist(), "true_distance": true[i].tolist()}
        )
    out["n_starts"] = [len(st) for st in starts]
    return out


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
    parser.add_argument("--policies", nargs="+", default=["paper", "guided"], choices=list(POLICIES))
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
    parser.add_argument(
        "--connectivity-only",
        action="store_true",
        help="for each scene: which sensor points disconnect the feasible starts from the goals "
        "(payload['connectivity'][scene]; no fit, no rollout), then stop",
    )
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
            "settings": {k: (_portable(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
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
            if args.connectivity_only:
                payload.setdefault("connectivity", {})[scene_name] = conn = _connectivity(
                    case, exact_grid, goals, starts, r, args.quick, args.seed, udf_config
                )
                for name, row in conn["subsets"].items():
                    print(f"{scene_name} {name}: {row['points']} points, connected starts {row['connected_starts']}")
                _write(args.out, payload)
                break
            entry = {
                "field": FIELDS[field_kind],
                "goals": [g.tolist() for g in goals],
                "n_starts": [len(s) for s in starts],
                "policies": {},
            }
            cloud_tree = kept_tree = genuine_tree = None
            inflation = 0.0
            if field_kind == "exact":
                field = exact_field
            else:
                from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled)

                if field_kind in SENSOR_FIELDS:
                    points, scan_grid, entry["flying_pixels"], kept, genuine = _sensor_points(
                        case, args.quick, args.seed, organised=field_kind == "sensor", udf_config=udf_config
                    )
                    genuine_tree = cKDTree(sim.to_normalized(np.asarray(genuine, np.float64)))
                    if field_kind == "sensor":  # the fit's filter ran: also measure against what it kept
                        kept_tree = cKDTree(sim.to_normalized(np.asarray(kept, np.float64)))
                else:
                    points, scan_grid = bench.reconstruct(case, RECON[field_kind], settings).points, None
                udf, fit_report = _fit(case, field_kind, points, udf_config, args.cache, grid=scan_grid)
                field = field_in_normalized_frame(udf, sim)
                entry["fit"] = fit_report
                entry["udf_preset"] = args.udf_preset
                entry["udf_config"] = udf_config.to_dict()
                full = sim.to_normalized(np.asarray(points, np.float64))
                full = full[np.all(np.isfinite(full), axis=1)]  # every point the sensor returned
                cloud_tree = cKDTree(full)
                entry["cloud_points"] = int(cloud_tree.n)
                if args.inflation == "auto":  # against the cloud the field was fitted to (after the filter)
                    fitted = full if kept_tree is None else np.asarray(kept_tree.data)
                    margin = field_error_margin(
                        field,
                        fitted,
                        band=r,
                        quantile=args.inflation_quantile,
                        n_queries=2000 if args.quick else 20_000,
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
                sides = POLICY_SIDES[policy_name]
                if sides is not None and grid is None:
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
                                    resolution=args.resolution,
                                    inflation=inflation if field_kind != "exact" else 0.0,
                                    metric_sides=sides,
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
                    if kept_tree is not None:
                        approach = closest_approach(traj, None, tree=kept_tree)
                        stats.setdefault("within_radius_kept", []).extend((approach < args.robot_radius).tolist())
                    if genuine_tree is not None:
                        approach = closest_approach(traj, None, tree=genuine_tree)
                        stats.setdefault("within_radius_genuine", []).extend((approach < args.robot_radius).tolist())
                    if sides is not None:
                        diag = _diagnose(policy, field, scene, sim, s, traj, reached, signed, cloud_tree, r)
                        stats.setdefault("diagnosis", []).append(diag)
                    ratio = np.asarray(out.path_length) / np.maximum(geodesic[gi], 1e-6)
                    stats["path_ratio"] += ratio[reached].tolist()
                n = len(stats["reached"])
                summary = {
                    "metric_sides": sides or "both",
                    "n_rollouts": n,
                    "reach_pct": 100.0 * float(np.mean(stats["reached"])) if n else None,
                    "collision_pct": 100.0 * float(np.mean(stats["collided"])) if n else None,
                    "mean_path_over_geodesic": float(np.mean(stats["path_ratio"])) if stats["path_ratio"] else None,
                    "min_true_clearance": min(stats["true_clearance"]) if stats["true_clearance"] else None,
                    "min_cloud_approach": min(stats["cloud_approach"]) if stats["cloud_approach"] else None,
                    "cloud_within_radius_pct": 100.0 * float(np.mean(stats["within_radius"]))
                    if stats.get("within_radius")
                    else None,
                    "cloud_within_radius_pct_kept": 100.0 * float(np.mean(stats["within_radius_kept"]))
                    if stats.get("within_radius_kept")
                    else None,
                    "cloud_within_radius_pct_not_flying": 100.0 * float(np.mean(stats["within_radius_genuine"]))
                    if stats.get("within_radius_genuine")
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
            inflation = entry.get("inflation") if name.startswith("guided") and field != "exact" else None
            lines.append(
                f"| {scene} | {field} | {name} | {row['n_rollouts']} | {fmt(row['reach_pct'], '{:.1f}')} | "
                f"{fmt(row['collision_pct'], '{:.1f}')} | {fmt(row['mean_path_over_geodesic'], '{:.3f}')} | "
                f"{fmt(row['min_true_clearance'])} | {fmt(row['min_cloud_approach'])} | "
                f"{_radius_cell(row)} | {fmt(inflation)} | {fmt(row['grid_s'])} | "
                f"{fmt(row['map_s_mean'])} | {fmt(row['rollout_s_mean'])} |"
            )
    return "\n".join(lines)


def _radius_cell(row: dict) -> str:
    """ "all" or "all / kept / not flying": the share of trajectories within the robot radius of
    any returned point, of the points the fit's filter kept, of the points that are not flying
    pixels (the last two where recorded: the sensor rows)."""
    values = [row.get(k) for k in ("cloud_within_radius_pct", "cloud_within_radius_pct_kept")]
    values.append(row.get("cloud_within_radius_pct_not_flying"))
    shown = [v for v in values if v is not None]
    if not shown:
        return "–"
    if len(shown) == 1:
        return f"{shown[0]:.1f}"
    return " / ".join("–" if v is None else f"{v:.1f}" for v in values)


def _portable(path: Path) -> str:
    """``path`` relative to the repository when inside it, else its name (no machine paths in the JSON)."""
    root = Path(__file__).resolve().parent.parent
    try:
        return str(path.resolve().relative_to(root))
    except ValueError:
        return path.name


def _write(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=float))
    tmp.replace(path)


if __name__ == "__main__":
    main()
